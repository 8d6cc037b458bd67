/// @file deposit.h
/// @brief Stable deposition, paper sections 4.1, 4.4 and 4.5: snow stability, the site search,
/// the shape function, the propagation of phi_dynamic and what a site cannot hold.
///
/// Angles are in degrees, lengths in metres (sim frame, Z up, gravity along -Z), volumes in
/// cubic metres.
///
/// Two departures from the paper, both so that the snow stays where it lands:
/// - **Conforming deposits.** The paper places F_s over the tangent plane at x_i and unions it
///   into phi_dynamic. We raise the surface itself by F_s(d) straight up, d the distance from the
///   site to each surface point (phi -= F_s(d) n.z at every band voxel, n and d taken at the
///   voxel's closest surface point). On level ground that is the paper's cap; on a curved or
///   bumpy surface the grid gains what the deposit says instead of a cap half buried in the
///   surface; and a steep surface takes little, so a rim's wall stays at 90 - theta_AOR instead
///   of growing outward over the edge, and snow does not grow sideways under an overhang.
/// - **Thin deposits.** A package carries V = pi r^2 C_alpha h (the paper's V_s for a deposit of
///   height h = snow.deposit_height_voxels), not a sphere of radius r: r stays the footprint and
///   the radius in the wind, and one propagation adds a layer about a voxel thick, so that many
///   overlapping deposits average to a smooth surface.
#pragma once

#include "levelset.h"

#include <cstdint>
#include <functional>

namespace snowpipe {

/// Angle of repose theta_AOR(T) in degrees for a temperature in degrees Celsius (paper 4.1, the
/// two-branch adaptation of Fearing's measurements). @throw std::invalid_argument outside [-35, 0].
double angle_of_repose(double temperature_c);

/// C_alpha of the shape-function volume V_s = pi h r^2 C_alpha (paper 4.5); alpha in [0, 1].
double shape_volume_coefficient(double alpha);

/// F_s(d): the stable snow height at distance @a d from the deposit's centre, for height @a h,
/// radius @a r and smoothing @a alpha (paper 4.5).
double shape_function(double d, double h, double r, double alpha);

/// h_AOR = r tan(theta - theta_AOR), clamped to [0, r] so the shape fits the domain (paper 4.5).
double stable_height(double theta_deg, double theta_aor_deg, double r);

/// Volume V_s under F_s on a plane (paper 4.5).
double shape_volume(double h, double r, double alpha);

/// theta: the angle between the unit normal @a n and the horizontal plane, degrees (paper 4.1).
double surface_angle_deg(const openvdb::Vec3d& n);

/// Unit vectors @a u, @a v spanning the plane perpendicular to the unit normal @a n.
void tangent_basis(const openvdb::Vec3d& n, openvdb::Vec3d& u, openvdb::Vec3d& v);

/// Whether surface point x may keep snow (art direction: snowpipe:receive = false refuses it).
using ReceiveTest = std::function<bool(const openvdb::Vec3d&)>;

struct DepositSettings {
    double angle_of_repose_deg = 0.0;  ///< theta_AOR (paper 4.1)
    double package_radius_m = 0.05;    ///< r_wp: the deposit's footprint radius
    double deposit_height_m = 0.01;    ///< h of one package's deposit on level ground
    double alpha = 0.8;                ///< shape-function smoothing (paper 4.5)
    /// What a site could not hold is dropped as unresolved below this fraction of a package.
    double min_remainder_fraction = 0.01;
    int max_propagations_per_site = 8;
};

/// A stable surface point where a slide package deposits (paper 4.4).
struct DepositSite {
    bool accepted = false;
    openvdb::Vec3d point{0.0};   ///< x_s on the zero level set
    openvdb::Vec3d normal{0.0};  ///< unit normal at x_s
    double stable_height = 0.0;  ///< h_AOR at x_s
};

/// What one package's deposit did.
struct DepositOutcome {
    double deposited_m3 = 0.0;   ///< the volume phi_dynamic gained (never more than offered)
    double remainder_m3 = 0.0;   ///< what the site could not hold
    int propagations = 0;
    /// The remainder is worth moving on: it leaves the site as a slide package that must first
    /// slide @a glide_steps voxel steps along the surface (so it cannot settle where it was full),
    /// from @a next_position, the site. Otherwise it is dropped (unresolved, or no surface around
    /// the site runs downhill). Sliding along the surface, it obeys the trace's edges and walls,
    /// so a remainder never jumps into shelter under an overhang.
    bool remainder_moves = false;
    openvdb::Vec3d next_position{0.0};
    uint16_t glide_steps = 0;
};

/// Stability, the site search and the propagation for one shot's settings. Stateless beyond
/// them: every method is const and safe to call from many threads on distinct grids.
class SnowDeposition {
public:
    /// @throw std::invalid_argument for a non-positive radius or height, or alpha outside (0, 1].
    explicit SnowDeposition(const DepositSettings& settings);

    /// The snow one wind package carries, m^3: V_s of a deposit of deposit_height_m (paper 4.5).
    double package_volume() const { return m_package_volume; }
    const DepositSettings& settings() const { return m_settings; }

    /// A point with unit normal @a n is stable when theta >= theta_AOR (paper 4.1).
    bool is_stable(const openvdb::Vec3d& n) const;

    /// The site for a slide package at surface point @a x_s: stable (4.1), allowed to keep snow
    /// and with a positive h_AOR (4.5); otherwise not accepted and the package moves on.
    DepositSite find_site(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s,
                          const ReceiveTest& can_receive) const;

    /// Deposit @a volume_m3 at @a site: as many conforming propagations as it takes, up to what
    /// the site holds stably. Every surface point in the footprint rises by at most its own
    /// h_AOR (so no deposit leaves a slope steeper than theta_AOR allows), and points that are
    /// unstable or may not keep snow do not rise. Voxels that changed are added to @a changed.
    DepositOutcome deposit(openvdb::FloatGrid& phi_dynamic, const DepositSite& site, double volume_m3,
                           const ReceiveTest* can_receive, openvdb::MaskGrid& changed) const;

private:
    struct Footprint;
    openvdb::Vec3d site_normal(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s) const;
    double propagate(openvdb::FloatGrid& phi_dynamic, const DepositSite& site, double volume_m3,
                     const ReceiveTest* can_receive, openvdb::MaskGrid& changed,
                     openvdb::Vec3d& terrain_normal) const;

    DepositSettings m_settings;
    double m_package_volume = 0.0;
};

} // namespace snowpipe
