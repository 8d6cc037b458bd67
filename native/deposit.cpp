#include "deposit.h"

#include <openvdb/tools/LevelSetTracker.h>
#include <openvdb/tools/Morphology.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/parallel_for.h>

#include <cmath>
#include <stdexcept>

namespace snowpipe {

namespace {
constexpr int kBoundarySamples = 16;     // points on the boundary circle of the domain
constexpr int kMaxInwardIterations = 16; // d_max iterations before giving up on a site
constexpr double kInsideTolerance = 0.02;  // voxels: the boundary circle counts as inside
constexpr int kNormalizeIterations = 2;  // Eikonal iterations per flush (tracker default: 3)

double degrees_to_radians(double deg) { return deg * M_PI / 180.0; }
} // namespace

void tangent_basis(const openvdb::Vec3d& n, openvdb::Vec3d& u, openvdb::Vec3d& v)
{
    const openvdb::Vec3d helper = std::abs(n[0]) < 0.9 ? openvdb::Vec3d(1, 0, 0) : openvdb::Vec3d(0, 1, 0);
    u = n.cross(helper);
    u.normalize();
    v = n.cross(u);
}

double angle_of_repose(double temperature_c)
{
    if (!(temperature_c >= -35.0 && temperature_c <= 0.0))
        throw std::invalid_argument("temperature must lie in [-35, 0] degrees C (paper 4.1)");
    if (temperature_c <= -8.5) return 50.0 - 30.0 * std::pow(std::abs(temperature_c + 6.0), -0.25);
    return -26.1418 / 8.5 * temperature_c;
}

double shape_volume_coefficient(double alpha)
{
    const double a2 = alpha * alpha;
    return a2 * (1.0 - 0.75 * alpha) + (1.0 + a2 * (2.0 * alpha - 3.0)) / 3.0;
}

double shape_function(double d, double h, double r, double alpha)
{
    if (d < 0.0) d = -d;
    if (d > r) return 0.0;
    if (d <= alpha * r) return -(h / (2.0 * alpha * r * r)) * d * d + h * (1.0 - 0.5 * alpha);
    return -(h / r) * d + h;
}

double shape_function_slope(double d, double h, double r, double alpha)
{
    if (d > r) return 0.0;
    if (d <= alpha * r) return -h * d / (alpha * r * r);
    return -h / r;
}

double stable_height(double theta_deg, double theta_aor_deg, double r)
{
    const double psi = degrees_to_radians(theta_deg - theta_aor_deg);
    if (psi <= 0.0) return 0.0;
    if (psi >= 0.5 * M_PI) return r;
    return std::min(r, r * std::tan(psi));
}

double shape_volume(double h, double r, double alpha)
{
    return M_PI * h * r * r * shape_volume_coefficient(alpha);
}

DepositSite find_deposit_site(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s,
                              const openvdb::Vec3d& n, double r)
{
    DepositSite site;
    openvdb::Vec3d u, v;
    tangent_basis(n, u, v);
    openvdb::Vec3d x_i = x_s;
    bool converged = false;
    for (int iteration = 0; iteration < kMaxInwardIterations; ++iteration) {
        double d_max = -std::numeric_limits<double>::max();
        for (int k = 0; k < kBoundarySamples; ++k) {
            const double t = 2.0 * M_PI * k / kBoundarySamples;
            d_max = std::max(d_max, phi_dynamic.value(x_i + r * (std::cos(t) * u + std::sin(t) * v)));
        }
        // On a curved surface the iteration approaches its fixed point from outside, so d_max
        // only tends to zero; within a fiftieth of a voxel it is zero for the grid.
        if (d_max <= kInsideTolerance * phi_dynamic.voxel_size()) { converged = true; break; }
        x_i -= d_max * n;
        if ((x_i - x_s).length() >= r) break;
    }
    // Paper 4.4: x_i must be inside phi_D, and the domain (radius r around x_i) must still hold
    // the original surface point x_s. The paper prints the second test as
    // |phi_D(x_i)| >= |x_s - x_i|, which an exact distance field meets with equality whenever x_s
    // is the closest point; we test what the sentence states, that x_s lies in the domain.
    if (!converged || phi_dynamic.value(x_i) > kInsideTolerance * phi_dynamic.voxel_size() ||
        (x_s - x_i).length() >= r)
        return site;
    site.accepted = true;
    site.center = x_i;
    return site;
}

bool site_raises_surface(const DepositSite& site, const openvdb::Vec3d& x_s, double h, double r,
                         double alpha)
{
    return site.accepted && (x_s - site.center).length() < shape_function(0.0, h, r, alpha);
}

openvdb::Vec3d lowest_boundary_point(const Propagation& p, const openvdb::Vec3d& terrain_normal,
                                     double level_angle_rad)
{
    constexpr double kLevelSine = 0.17364817766693033;  // sin(10 deg)
    const openvdb::Vec3d up = terrain_normal.lengthSqr() > 0.0 ? terrain_normal : p.normal;
    openvdb::Vec3d u, v;
    tangent_basis(up, u, v);
    // Downhill within the terrain's tangent plane. The propagation's own plane can be tilted
    // (a site on the flank of an earlier cap), and a point r along it may lie under a thin
    // sheet, where the closest point is the sheet's underside.
    openvdb::Vec3d downhill = openvdb::Vec3d(0, 0, -1) + up[2] * up;
    if (downhill.length() < kLevelSine)
        downhill = std::cos(level_angle_rad) * u + std::sin(level_angle_rad) * v;
    downhill.normalize();
    // A little above the surface, so that the closest point transform lands on this side of it.
    return p.center + p.radius * downhill + 0.25 * p.radius * up;
}

double apply_propagation(openvdb::FloatGrid& phi_dynamic, const Propagation& p, double alpha,
                         openvdb::MaskGrid& changed)
{
    // Inside fraction of a voxel from its signed distance: a linear ramp one voxel wide.
    const double inv_dx = 1.0 / phi_dynamic.voxelSize()[0];
    const auto inside = [inv_dx](double phi) { return openvdb::math::Clamp(0.5 - phi * inv_dx, 0.0, 1.0); };
    double gained = 0.0;
    const float band = phi_dynamic.background();
    const double dx = phi_dynamic.voxelSize()[0];
    const double reach = p.radius + band;
    const openvdb::math::Transform& xform = phi_dynamic.transform();
    const openvdb::Vec3d c = xform.worldToIndex(p.center);
    const double reach_voxels = reach / dx;
    const openvdb::Coord lo(openvdb::Coord::floor(c - openvdb::Vec3d(reach_voxels)));
    const openvdb::Coord hi(openvdb::Coord::ceil(c + openvdb::Vec3d(reach_voxels)));
    auto acc = phi_dynamic.getAccessor();
    auto mask = changed.getAccessor();
    openvdb::Coord ijk;
    for (ijk[0] = lo[0]; ijk[0] <= hi[0]; ++ijk[0]) {
        for (ijk[1] = lo[1]; ijk[1] <= hi[1]; ++ijk[1]) {
            for (ijk[2] = lo[2]; ijk[2] <= hi[2]; ++ijk[2]) {
                const openvdb::Vec3d offset = xform.indexToWorld(ijk) - p.center;
                const double dist = offset.length();
                if (dist > reach) continue;
                // Shape solid: under F_s over the tangent plane, inside the spherical domain.
                const double z = offset.dot(p.normal);
                const double d = (offset - z * p.normal).length();
                const double slope = shape_function_slope(d, p.height, p.radius, alpha);
                const double top = (z - shape_function(d, p.height, p.radius, alpha)) /
                                   std::sqrt(1.0 + slope * slope);
                // Bounded below one voxel under the tangent plane: the surface there is inside
                // already (d_max <= 0), and an unbounded lower half-ball would poke out of thin
                // solids (a one-quad ground plane) and hang snow underneath them.
                const double below = -z - dx;
                const float shape = static_cast<float>(std::max({top, dist - p.radius, below}));
                const float old_value = acc.getValue(ijk);
                if (shape < old_value) {
                    const float new_value = std::max(shape, -band);
                    gained += inside(new_value) - inside(old_value);
                    acc.setValue(ijk, new_value);
                    mask.setValueOn(ijk);
                }
            }
        }
    }
    return gained * dx * dx * dx;
}

namespace {
// Renormalization may push phi_D above phi_S by a fraction of a voxel; phi_D <= phi_S holds by
// construction (paper 4), so clamp it back (and into the band).
float solid_bounded(float phi_d, float phi_s, float band)
{
    return openvdb::math::Clamp(std::min(phi_d, phi_s), -band, band);
}

void restore_solid_bound(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static)
{
    openvdb::tree::LeafManager<openvdb::FloatTree> leaves(phi_dynamic.tree());
    const float band = phi_dynamic.background();
    tbb::parallel_for(leaves.leafRange(), [&](const auto& range) {
        auto solid = phi_static.getConstAccessor();
        for (auto leaf = range.begin(); leaf; ++leaf)
            for (auto it = leaf->beginValueOn(); it; ++it)
                it.setValue(solid_bounded(*it, solid.getValue(it.getCoord()), band));
    });
}
} // namespace

void renormalize_local(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static,
                       const openvdb::MaskGrid& changed)
{
    if (changed.tree().empty()) return;
    constexpr int kStencil = 3;  // the WENO5 stencil reads three voxels around each updated one
    // The union min(phi, phi_shape) is already a distance field away from the crease where the
    // shape meets the old surface, so the changed voxels plus one layer are what needs fixing.
    openvdb::MaskGrid region(changed);
    openvdb::tools::dilateActiveValues(region.tree(), 1, openvdb::tools::NN_FACE_EDGE_VERTEX,
                                       openvdb::tools::IGNORE_TILES);
    region.tree().topologyIntersection(phi_dynamic.tree());
    // LevelSetTracker visits every leaf of the grid it is given, so hand it a grid made of just
    // the leaves around the change: the cost then follows the flush, not the whole band.
    openvdb::MaskGrid support(region);
    openvdb::tools::dilateActiveValues(support.tree(), kStencil, openvdb::tools::NN_FACE_EDGE_VERTEX,
                                       openvdb::tools::IGNORE_TILES);
    openvdb::FloatGrid::Ptr local = openvdb::FloatGrid::create(phi_dynamic.background());
    local->setTransform(phi_dynamic.transform().copy());
    local->setGridClass(openvdb::GRID_LEVEL_SET);
    {
        auto source = phi_dynamic.getConstAccessor();
        auto target = local->getAccessor();
        for (auto leaf = support.tree().cbeginLeaf(); leaf; ++leaf) {
            const openvdb::FloatTree::LeafNodeType* from = source.probeConstLeaf(leaf->origin());
            if (from) target.addLeaf(new openvdb::FloatTree::LeafNodeType(*from));
            else target.addTile(1, leaf->origin(), source.getValue(leaf->origin()), false);
        }
    }
    openvdb::tools::LevelSetTracker<openvdb::FloatGrid> tracker(*local);
    tracker.setNormCount(kNormalizeIterations);
    tracker.normalize(&region.tree());
    {
        auto target = phi_dynamic.getAccessor();
        auto solid = phi_static.getConstAccessor();
        const auto from = local->getConstAccessor();
        const float band = phi_dynamic.background();
        // region lies within phi_dynamic's active voxels (the intersection above).
        for (auto it = region.tree().cbeginValueOn(); it; ++it) {
            const openvdb::Coord ijk = it.getCoord();
            target.setValue(ijk, solid_bounded(from.getValue(ijk), solid.getValue(ijk), band));
        }
    }
}

void renormalize_full(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static)
{
    openvdb::tools::LevelSetTracker<openvdb::FloatGrid> tracker(phi_dynamic);
    tracker.normalize();
    restore_solid_bound(phi_dynamic, phi_static);
}

} // namespace snowpipe
