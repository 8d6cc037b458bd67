/// @file deposit.h
/// @brief Snow stability and stable deposition: paper sections 4.1, 4.4 and 4.5.
///
/// Angles are in degrees, lengths in metres (sim frame, Z up), volumes in cubic metres.
#pragma once

#include "levelset.h"

#include <cstdint>
#include <vector>

namespace snowpipe {

/// Angle of repose theta_AOR(T) in degrees for a temperature in degrees Celsius (paper 4.1, the
/// two-branch adaptation of Fearing's measurements). @throw std::invalid_argument outside [-35, 0].
double angle_of_repose(double temperature_c);

/// C_alpha of the shape-function volume V_s = pi h r^2 C_alpha (paper 4.5); alpha in [0, 1].
double shape_volume_coefficient(double alpha);

/// F_s(d): the stable snow height above the tangent plane at in-plane distance @a d from x_i,
/// for height @a h, slide package radius @a r and smoothing @a alpha (paper 4.5).
double shape_function(double d, double h, double r, double alpha);

/// dF_s/dd, used to turn the height field into an approximate signed distance.
double shape_function_slope(double d, double h, double r, double alpha);

/// h_AOR = r tan(theta - theta_AOR), clamped to [0, r] so the shape fits the domain (paper 4.5).
double stable_height(double theta_deg, double theta_aor_deg, double r);

/// Volume V_s between F_s and the tangent plane (paper 4.5).
double shape_volume(double h, double r, double alpha);

/// Unit vectors @a u, @a v spanning the plane perpendicular to the unit normal @a n.
void tangent_basis(const openvdb::Vec3d& n, openvdb::Vec3d& u, openvdb::Vec3d& v);

/// One buffered level set propagation: the shape function placed at x_i with normal n.
struct Propagation {
    openvdb::Vec3d center{0.0};  ///< x_i, metres
    openvdb::Vec3d normal{0.0};  ///< unit surface normal at x_s
    double radius = 0.0;     ///< r_sp, metres
    double height = 0.0;     ///< h_AOR, metres
};

/// Where a stable slide package would deposit, after moving inwards to x_i (paper 4.4).
struct DepositSite {
    bool accepted = false;
    openvdb::Vec3d center{0.0};  ///< x_i
};

/// Move a slide package at surface point @a x_s (normal @a n) inwards by the largest positive
/// phi_dynamic on its boundary circle until that is <= 0, then apply both rejection checks of
/// paper 4.4. Rejected sites leave the package to slide on.
DepositSite find_deposit_site(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s,
                              const openvdb::Vec3d& n, double r);

/// Whether the shape function placed at the site reaches back out past x_s: when x_i had to move
/// in further than the shape's peak F_s(0) = h (1 - alpha/2), the propagation would be buried in
/// the surface it is meant to build on (paper 4.5 notes the tangent plane may lie inside), add
/// next to no snow, and the package should move on instead.
bool site_raises_surface(const DepositSite& site, const openvdb::Vec3d& x_s, double h, double r,
                         double alpha);

/// The lowest point of the boundary circle of a propagation (where a remainder package starts).
/// "Lowest" follows @a terrain_normal, the surface normal at the scale of the package rather
/// than of the bumps earlier packages left (each cap's flank would otherwise steer every
/// remainder straight away from it, and a package's snow would march off in a line). Where the
/// terrain is level (under 10 degrees) every boundary point is lowest; @a level_angle_rad then
/// picks one, so that a seeded random angle spreads remainders evenly.
openvdb::Vec3d lowest_boundary_point(const Propagation& p, const openvdb::Vec3d& terrain_normal,
                                     double level_angle_rad);

/// Union the shape-function solid of @a p into @a phi_dynamic (phi = min(phi, phi_shape)) inside
/// the propagation domain (sphere of radius r around x_i, grown by the narrow band so the band
/// follows the new surface). Voxels whose value changed are added to @a changed.
/// @return the volume (m^3) the grid gained, from the voxels' inside fractions. It is less than
/// V_s where the tangent plane already lies inside the surface (paper 4.5), and the caller keeps
/// the difference in the package so that no snow is created or destroyed.
double apply_propagation(openvdb::FloatGrid& phi_dynamic, const Propagation& p, double alpha,
                       openvdb::MaskGrid& changed);

/// Renormalize phi_dynamic only where @a changed (plus one voxel) says the last flush touched it
/// (the paper's suggested future work, section 6), then restore phi_D <= phi_S. The tracker runs
/// on a grid of just the leaves around the change, so the cost follows the flush, not the band.
void renormalize_local(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static,
                       const openvdb::MaskGrid& changed);

/// Full-band LevelSetTracker::normalize, as the paper does; kept for the benchmark comparison.
void renormalize_full(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static);

} // namespace snowpipe
