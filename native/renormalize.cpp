// Renormalization of phi_dynamic (declared in levelset.h). Its own translation unit: the
// LevelSetTracker headers are heavy, and the 2-core CI builds the units in parallel.
#include "levelset.h"

#include <openvdb/tools/LevelSetTracker.h>
#include <openvdb/tools/Morphology.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/parallel_for.h>

#include <cmath>
#include <vector>

namespace snowpipe {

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
    constexpr int kNormalizeIterations = 2;  // Eikonal iterations per flush (tracker default: 3)
    // The deposit keeps phi a distance field up to its own small slope, so the changed voxels
    // plus one layer are what needs fixing.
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
    // region lies within phi_dynamic's active voxels (the intersection above), so each of its
    // leaves has one in phi_dynamic, and the leaves are written side by side.
    const float band = phi_dynamic.background();
    openvdb::tree::LeafManager<const openvdb::MaskTree> region_leaves(region.tree());
    std::vector<const openvdb::MaskTree::LeafNodeType*> without_leaf(region_leaves.leafCount(), nullptr);
    // Leaves and accessors share setValueOn/setValueOff by coordinate.
    const auto write_back = [&](const openvdb::MaskTree::LeafNodeType& mask, auto& target) {
        auto solid = phi_static.getConstAccessor();
        const auto from = local->getConstAccessor();
        for (auto it = mask.cbeginValueOn(); it; ++it) {
            const openvdb::Coord ijk = it.getCoord();
            const float value = solid_bounded(from.getValue(ijk), solid.getValue(ijk), band);
            if (std::abs(value) >= band) target.setValueOff(ijk, std::copysign(band, value));
            else target.setValueOn(ijk, value);
        }
    };
    tbb::parallel_for(tbb::blocked_range<size_t>(0, region_leaves.leafCount(), 8), [&](const auto& r) {
        for (size_t l = r.begin(); l < r.end(); ++l) {
            const auto& mask = region_leaves.leaf(l);
            if (auto* leaf = phi_dynamic.tree().probeLeaf(mask.origin())) write_back(mask, *leaf);
            else without_leaf[l] = &mask;
        }
    });
    auto target = phi_dynamic.getAccessor();
    for (const auto* mask : without_leaf)
        if (mask) write_back(*mask, target);
}

size_t settle_snow(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static, int iterations)
{
    constexpr double kLambda = 0.125;  // below 1/6: the explicit 7-point step stays stable
    const double dx = phi_dynamic.voxelSize()[0];
    struct Voxel { openvdb::Coord ijk; float weight; };
    std::vector<Voxel> region;
    {
        auto solid = phi_static.getConstAccessor();
        for (auto it = phi_dynamic.cbeginValueOn(); it; ++it) {
            if (std::abs(*it) >= 3.0 * dx) continue;
            const double thickness = (solid.getValue(it.getCoord()) - *it) / dx;
            const double weight = openvdb::math::Clamp(thickness - 1.0, 0.0, 1.0);
            if (weight > 0.0) region.push_back({it.getCoord(), static_cast<float>(weight)});
        }
    }
    if (region.empty() || iterations <= 0) return 0;
    std::vector<float> old_values(region.size()), values(region.size());
    {
        auto acc = phi_dynamic.getConstAccessor();
        for (size_t i = 0; i < region.size(); ++i) old_values[i] = acc.getValue(region[i].ijk);
    }
    const auto volume_change = [&](const std::vector<float>& now) {
        double sum = 0.0;
        for (size_t i = 0; i < region.size(); ++i)
            sum += inside_fraction(now[i], dx) - inside_fraction(old_values[i], dx);
        return sum * dx * dx * dx;
    };
    auto acc = phi_dynamic.getAccessor();
    for (int step = 0; step < iterations; ++step) {
        for (size_t i = 0; i < region.size(); ++i) {  // Jacobi: every voxel reads the last step
            const openvdb::Coord& c = region[i].ijk;
            const double sum = acc.getValue(c.offsetBy(1, 0, 0)) + acc.getValue(c.offsetBy(-1, 0, 0)) +
                               acc.getValue(c.offsetBy(0, 1, 0)) + acc.getValue(c.offsetBy(0, -1, 0)) +
                               acc.getValue(c.offsetBy(0, 0, 1)) + acc.getValue(c.offsetBy(0, 0, -1));
            const double phi = acc.getValue(c);
            values[i] = static_cast<float>(phi + kLambda * region[i].weight * (sum - 6.0 * phi));
        }
        for (size_t i = 0; i < region.size(); ++i) acc.setValue(region[i].ijk, values[i]);
    }
    // Give back what the flow moved: a uniform offset of the smoothed surface, weighted as the flow.
    double surface_weight = 0.0;
    for (size_t i = 0; i < region.size(); ++i)
        if (std::abs(values[i]) < 0.5 * dx) surface_weight += region[i].weight;
    if (surface_weight > 0.0) {
        const double offset = volume_change(values) / (surface_weight * dx * dx);
        for (size_t i = 0; i < region.size(); ++i) {
            values[i] = static_cast<float>(values[i] + offset * region[i].weight);
            acc.setValue(region[i].ijk, values[i]);
        }
    }
    // The flow of a distance field by its own Laplacian keeps it one up to the curvature it
    // smooths away, so no renormalization follows (the next flush's takes care of what is left);
    // phi_D <= phi_S must hold all the same.
    auto solid = phi_static.getConstAccessor();
    const float band = phi_dynamic.background();
    for (size_t i = 0; i < region.size(); ++i)
        acc.setValue(region[i].ijk, solid_bounded(values[i], solid.getValue(region[i].ijk), band));
    return region.size();
}

void renormalize_full(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static)
{
    openvdb::tools::LevelSetTracker<openvdb::FloatGrid> tracker(phi_dynamic);
    tracker.normalize();
    restore_solid_bound(phi_dynamic, phi_static);
}

} // namespace snowpipe
