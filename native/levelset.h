/// @file levelset.h
/// @brief The dual level sets (paper 3 and 4): phi_static for the scene's solids and
/// phi_dynamic = solids + snow, with sampling, the closest point transform and snow extraction.
///
/// All grids share one linear transform: voxel centres sit at integer index coordinates times
/// the voxel size, world space is the sim frame (metres, Z up). Level set values are metres.
#pragma once

#include <openvdb/openvdb.h>
#include <openvdb/tools/Interpolation.h>

#include <cstdint>
#include <vector>

namespace snowpipe {

/// Linear transform with voxel size @a voxel_size_m (metres) and voxel centres on k * voxel_size.
openvdb::math::Transform::Ptr make_transform(double voxel_size_m);

/// Narrow band half-width in voxels: at least the package radius plus a few voxels (paper 4.3:
/// the band must hold |phi| <= r_wp for collision tests) plus room for the renormalization stencil.
int narrow_band_half_width(double package_radius_m, double voxel_size_m);

/// Read-only trilinear access to a level set for one thread: values, gradients and the CPT.
class LevelSetSampler {
public:
    explicit LevelSetSampler(const openvdb::FloatGrid& grid)
        : m_grid(grid), m_accessor(grid.getConstAccessor()),
          m_voxel_size(grid.voxelSize()[0]) {}

    /// phi at @a x (metres, sim frame), trilinear.
    double value(const openvdb::Vec3d& x) const {
        const openvdb::Vec3d ijk = m_grid.transform().worldToIndex(x);
        return openvdb::tools::BoxSampler::sample(m_accessor, ijk);
    }
    /// Central-difference gradient of the trilinear field, one voxel apart.
    openvdb::Vec3d gradient(const openvdb::Vec3d& x) const {
        const double h = m_voxel_size;
        return openvdb::Vec3d(value(x + openvdb::Vec3d(h, 0, 0)) - value(x - openvdb::Vec3d(h, 0, 0)),
                              value(x + openvdb::Vec3d(0, h, 0)) - value(x - openvdb::Vec3d(0, h, 0)),
                              value(x + openvdb::Vec3d(0, 0, h)) - value(x - openvdb::Vec3d(0, 0, h)))
               / (2.0 * h);
    }
    /// Unit normal (paper eq. 5); zero where the gradient vanishes (outside the band).
    openvdb::Vec3d normal(const openvdb::Vec3d& x) const {
        openvdb::Vec3d g = gradient(x);
        const double len = g.length();
        return len > 1e-12 ? g / len : openvdb::Vec3d(0.0);
    }
    /// Closest point transform x_s = x - phi(x) grad phi(x) (paper eq. 6), iterated because the
    /// discrete field is only approximately a distance function.
    openvdb::Vec3d closest_point(openvdb::Vec3d x, int iterations = 3) const {
        for (int i = 0; i < iterations; ++i) {
            const double phi = value(x);
            if (std::abs(phi) < 1e-3 * m_voxel_size) break;
            x -= phi * normal(x);
        }
        return x;
    }
    double voxel_size() const { return m_voxel_size; }
    const openvdb::FloatGrid& grid() const { return m_grid; }

private:
    const openvdb::FloatGrid& m_grid;
    openvdb::FloatGrid::ConstAccessor m_accessor;
    double m_voxel_size;
};

/// phi_snow = max(phi_dynamic, -phi_static), the CSG difference of paper Fig. 3, where there is
/// snow: on the voxels where phi_dynamic lies at least @a min_thickness_m below phi_static (thinner
/// slivers are renormalization noise), grown by @a half_width_voxels. Everything else, the solids'
/// interiors included, is inactive and outside (background +half_width voxels), so no snow can
/// hide inside a solid. With @a cover_thickness_m > 0, snow thinner than that reaches down into
/// the solid under it until it is that thick (never deeper): a level set cannot hold a layer much
/// thinner than a voxel, and a mesh of the first frames of a buildup would otherwise show
/// scattered flecks instead of the dusting they hold. Its top, the surface that shows, stays put;
/// its volume grows by what it reaches into the solid, so measure volumes with 0. The result is a
/// narrow band (restrict_band): voxels deeper in the snow than @a half_width_voxels are inactive
/// inside values, so a thick drift costs its surface, not its volume.
openvdb::FloatGrid::Ptr snow_level_set(const openvdb::FloatGrid& phi_dynamic,
                                       const openvdb::FloatGrid& phi_static,
                                       double min_thickness_m, int half_width_voxels,
                                       double cover_thickness_m = 0.0);

/// Narrow @a grid's band to @a half_width_voxels (voxel units; at most its own, the background):
/// active voxels with |phi| at or beyond it become inactive, every inactive value becomes plus or
/// minus the new width by its sign, and leaves left with no active voxel collapse to inside or
/// outside tiles (tools::pruneLevelSet). Values inside the new band, and so the zero crossing and
/// a mesh of it, are unchanged. Publishing uses it: the sim's band is about r_wp / dx + 3 voxels
/// (29 at 512 voxels for fig10), a renderer or mesher needs two or three.
void restrict_band(openvdb::FloatGrid& grid, int half_width_voxels);

/// The band a grid gets when a caller asks for @a requested voxels (0 = its own) of one whose
/// values are known only @a own voxels out.
inline int requested_band(int requested, int own) { return requested > 0 && requested < own ? requested : own; }

/// Renormalize phi_dynamic only where @a changed (plus one voxel) says the last flush touched it
/// (the paper's suggested future work, section 6), then restore phi_D <= phi_S. The tracker runs
/// on a grid of just the leaves around the change, so the cost follows the flush, not the band.
/// Voxels that end at the band's clamp are deactivated, so the band follows the rising snow
/// instead of thickening under it.
void renormalize_local(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static,
                       const openvdb::MaskGrid& changed);

/// Settle the snow: @a iterations steps of curvature flow, phi += lambda * (discrete Laplacian),
/// on the voxels of phi_dynamic within three voxels of its surface where the snow is at least
/// one voxel thick (at full strength from two), then one uniform correction that gives back the
/// volume the flow moved (by inside_volume); phi_D <= phi_S is restored. Grid-scale roughness
/// (two-voxel waves halve each step) goes; the solid, bare ground and thin cap edges stay put,
/// and smoothing never steepens a slope, so theta_AOR still holds. Returns the voxels touched.
size_t settle_snow(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static, int iterations);

/// Full-band LevelSetTracker::normalize, as the paper does; kept for the benchmark comparison.
void renormalize_full(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static);

/// Volume (m^3) enclosed by the zero level set, from tools::LevelSetMeasure.
double level_set_volume(const openvdb::FloatGrid& grid);

/// Inside fraction of a voxel whose level set value is @a phi, for voxel size @a dx: a linear ramp
/// one voxel wide. Summed over voxels it is exact on average for any unit-gradient field, wherever
/// the surface sits between voxel centres (tools::LevelSetMeasure is biased by that position, by
/// up to a tenth of a voxel times the area, which swamps a thin layer of snow).
inline double inside_fraction(double phi, double dx) { return openvdb::math::Clamp(0.5 - phi / dx, 0.0, 1.0); }

/// Volume (m^3) the voxels of @a grid's leaves hold by inside_fraction; inactive tiles count whole
/// when inside. The estimator the deposits book their volume with.
double inside_volume(const openvdb::FloatGrid& grid);

/// inside_volume(@a a) - inside_volume(@a b) over the voxels where they differ, without summing
/// either solid's interior: the snow between phi_static (@a b) and phi_dynamic (@a a). Leaves are
/// summed in a fixed order, so the result does not depend on the thread count.
double inside_volume_difference(const openvdb::FloatGrid& a, const openvdb::FloatGrid& b);

/// Triangle mesh of the zero level set (volumeToMesh), faces wound outward (counter-clockwise
/// seen from outside), with unit outward vertex normals: the area-weighted normal of the faces
/// around each vertex, so that they agree with the winding (phi's gradient does not across a
/// layer thinner than its stencil). @a adaptivity in
/// [0, 1] is volumeToMesh's: 0 gives one vertex per surface voxel, more merges voxels where the
/// surface is flat (fewer, larger polygons; the vertices stay on the surface).
struct SurfaceMesh {
    std::vector<openvdb::Vec3f> points;    ///< metres, sim frame
    std::vector<openvdb::Vec3f> normals;   ///< unit, outward, area-weighted from the faces
    std::vector<openvdb::Vec3I> triangles;
    std::vector<openvdb::Vec4I> quads;
};
SurfaceMesh mesh_level_set(const openvdb::FloatGrid& grid, double adaptivity = 0.0);

/// Index-space bounding box of the active voxels (empty box for an empty grid).
openvdb::CoordBBox active_bounds(const openvdb::FloatGrid& grid);

/// World z of the highest point of the surface: over the voxels at or inside it, the largest
/// z - phi, the surface's height above the voxel where it is level. -infinity for a grid with
/// nothing inside.
double highest_surface_z(const openvdb::FloatGrid& grid);

} // namespace snowpipe
