// Renormalization of phi_dynamic (declared in levelset.h). Its own translation unit: the
// LevelSetTracker headers are heavy, and the 2-core CI builds the units in parallel.
#include "levelset.h"

#include <openvdb/tools/LevelSetTracker.h>
#include <openvdb/tools/Morphology.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/parallel_for.h>

#include <cmath>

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
    {
        auto target = phi_dynamic.getAccessor();
        auto solid = phi_static.getConstAccessor();
        const auto from = local->getConstAccessor();
        const float band = phi_dynamic.background();
        // region lies within phi_dynamic's active voxels (the intersection above).
        for (auto it = region.tree().cbeginValueOn(); it; ++it) {
            const openvdb::Coord ijk = it.getCoord();
            const float value = solid_bounded(from.getValue(ijk), solid.getValue(ijk), band);
            if (std::abs(value) >= band) target.setValueOff(ijk, std::copysign(band, value));
            else target.setValue(ijk, value);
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
