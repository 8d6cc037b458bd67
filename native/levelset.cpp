#include "levelset.h"

#include <openvdb/tools/ChangeBackground.h>
#include <openvdb/tools/LevelSetMeasure.h>
#include <openvdb/tools/Morphology.h>
#include <openvdb/tools/Prune.h>
#include <openvdb/tools/VolumeToMesh.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>

#include <algorithm>
#include <cmath>
#include <limits>

namespace snowpipe {

openvdb::math::Transform::Ptr make_transform(double voxel_size_m)
{
    return openvdb::math::Transform::createLinearTransform(voxel_size_m);
}

int narrow_band_half_width(double package_radius_m, double voxel_size_m)
{
    return static_cast<int>(std::ceil(package_radius_m / voxel_size_m)) + 3;
}

openvdb::FloatGrid::Ptr snow_level_set(const openvdb::FloatGrid& phi_dynamic,
                                       const openvdb::FloatGrid& phi_static,
                                       double min_thickness_m, int half_width_voxels,
                                       double cover_thickness_m)
{
    const double dx = phi_dynamic.voxelSize()[0];
    const float band = static_cast<float>(half_width_voxels * dx);
    const float thickness = static_cast<float>(min_thickness_m);
    const float outside = static_cast<float>(0.5 * dx) + 1e-6f;
    const float cover = static_cast<float>(cover_thickness_m);
    // Where there is snow: phi_D clearly below phi_S, inside the snow or near its top. phi_D's
    // active voxels, less the others, leaf by leaf in parallel (publishing takes this per frame).
    openvdb::MaskGrid::Ptr where = openvdb::MaskGrid::create(false);
    where->setTransform(phi_dynamic.transform().copy());
    where->tree().topologyUnion(phi_dynamic.tree());
    where->tree().voxelizeActiveTiles();
    {
        openvdb::tree::LeafManager<openvdb::MaskTree> mask_leaves(where->tree());
        tbb::parallel_for(mask_leaves.leafRange(), [&](const auto& range) {
            auto dynamic = phi_dynamic.getConstAccessor();
            auto solid = phi_static.getConstAccessor();
            for (auto leaf = range.begin(); leaf; ++leaf)
                for (auto it = leaf->beginValueOn(); it; ++it) {
                    const openvdb::Coord ijk = it.getCoord();
                    if (!(solid.getValue(ijk) - dynamic.getValue(ijk) > thickness)) leaf->setValueOff(it.pos());
                }
        });
    }
    openvdb::tools::pruneInactive(where->tree());
    openvdb::tools::dilateActiveValues(where->tree(), half_width_voxels, openvdb::tools::NN_FACE_EDGE_VERTEX,
                                       openvdb::tools::IGNORE_TILES);
    openvdb::FloatGrid::Ptr snow = openvdb::FloatGrid::create(band);
    snow->setTransform(phi_dynamic.transform().copy());
    snow->setGridClass(openvdb::GRID_LEVEL_SET);
    snow->setName("snow");
    snow->tree().topologyUnion(where->tree());
    openvdb::tree::LeafManager<openvdb::FloatTree> leaves(snow->tree());
    tbb::parallel_for(leaves.leafRange(), [&](const auto& range) {
        auto dynamic = phi_dynamic.getConstAccessor();
        auto solid = phi_static.getConstAccessor();
        for (auto leaf = range.begin(); leaf; ++leaf) {
            for (auto it = leaf->beginValueOn(); it; ++it) {
                const openvdb::Coord ijk = it.getCoord();
                const float d = dynamic.getValue(ijk), s = solid.getValue(ijk);
                // Thinner than min_thickness is bare solid: at least half a voxel outside, so that
                // no voxel of a bare surface counts as part inside (and no sliver starts there).
                const float depth_into_solid = std::max(0.0f, cover - (s - d));
                const float value = s - d > thickness ? std::max(d, -s - depth_into_solid)
                                                      : std::max({d, -s, outside});
                it.setValue(openvdb::math::Clamp(value, -band, band));
            }
        }
    });
    restrict_band(*snow, half_width_voxels);
    return snow;
}

void restrict_band(openvdb::FloatGrid& grid, int half_width_voxels)
{
    const float width = std::min(static_cast<float>(half_width_voxels * grid.voxelSize()[0]),
                                 std::abs(grid.background()));
    openvdb::tree::LeafManager<openvdb::FloatTree> leaves(grid.tree());
    leaves.foreach([width](openvdb::FloatTree::LeafNodeType& leaf, size_t) {
        for (auto it = leaf.beginValueOn(); it; ++it)
            if (std::abs(*it) >= width) it.setValueOff();
    });
    // Inactive values keep their sign (inside or outside) and take the new width.
    openvdb::tools::changeLevelSetBackground(leaves, width);
    openvdb::tools::pruneLevelSet(grid.tree());
}

double level_set_volume(const openvdb::FloatGrid& grid)
{
    if (grid.tree().activeVoxelCount() == 0) return 0.0;
    return openvdb::tools::levelSetVolume(grid, /*useWorldSpace=*/true);
}

namespace {
/// Sum of f(leaf) over the leaves of @a tree in a fixed order: per-leaf partial sums, added serially.
template <typename F>
double sum_over_leaves(const openvdb::FloatTree& tree, const F& f)
{
    openvdb::tree::LeafManager<const openvdb::FloatTree> leaves(tree);
    std::vector<double> partial(leaves.leafCount(), 0.0);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, leaves.leafCount(), 16), [&](const auto& r) {
        for (size_t i = r.begin(); i < r.end(); ++i) partial[i] = f(leaves.leaf(i));
    });
    double sum = 0.0;
    for (double p : partial) sum += p;
    return sum;
}
} // namespace

double inside_volume(const openvdb::FloatGrid& grid)
{
    const double dx = grid.voxelSize()[0];
    double voxels = sum_over_leaves(grid.tree(), [&](const openvdb::FloatTree::LeafNodeType& leaf) {
        double s = 0.0;
        for (auto it = leaf.cbeginValueAll(); it; ++it) s += inside_fraction(*it, dx);
        return s;
    });
    auto tile = grid.tree().cbeginValueAll();
    tile.setMaxDepth(openvdb::FloatTree::ValueAllCIter::LEAF_DEPTH - 1);  // tiles only: voxels done above
    for (; tile; ++tile)
        if (*tile < 0.0f) voxels += double(tile.getVoxelCount());
    return voxels * dx * dx * dx;
}

double inside_volume_difference(const openvdb::FloatGrid& a, const openvdb::FloatGrid& b)
{
    const double dx = a.voxelSize()[0];
    using Leaf = openvdb::FloatTree::LeafNodeType;
    const auto over_a = [&](const Leaf& leaf) {
        auto other = b.getConstAccessor();
        double s = 0.0;
        for (auto it = leaf.cbeginValueAll(); it; ++it)
            s += inside_fraction(*it, dx) - inside_fraction(other.getValue(it.getCoord()), dx);
        return s;
    };
    const auto over_b_only = [&](const Leaf& leaf) {
        auto other = a.getConstAccessor();
        if (other.probeConstLeaf(leaf.origin())) return 0.0;  // counted with a's leaves
        double s = 0.0;
        for (auto it = leaf.cbeginValueAll(); it; ++it)
            s += inside_fraction(other.getValue(it.getCoord()), dx) - inside_fraction(*it, dx);
        return s;
    };
    return (sum_over_leaves(a.tree(), over_a) + sum_over_leaves(b.tree(), over_b_only)) * dx * dx * dx;
}

SurfaceMesh mesh_level_set(const openvdb::FloatGrid& grid, double adaptivity)
{
    SurfaceMesh mesh;
    if (grid.tree().activeVoxelCount() == 0) return mesh;
    std::vector<openvdb::Vec3s> points;
    std::vector<openvdb::Vec3I> triangles;
    std::vector<openvdb::Vec4I> quads;
    openvdb::tools::volumeToMesh(grid, points, triangles, quads, /*isovalue=*/0.0,
                                 adaptivity, /*relaxDisorientedTriangles=*/true);
    // volumeToMesh winds faces inward; published meshes face out.
    for (auto& t : triangles) std::swap(t[0], t[2]);
    for (auto& q : quads) std::swap(q[1], q[3]);
    mesh.points.assign(points.begin(), points.end());
    mesh.triangles = std::move(triangles);
    mesh.quads = std::move(quads);
    // Each vertex takes the area-weighted normal of its faces, not phi's gradient: across snow
    // thinner than the gradient's two-voxel stencil the gradient reads the layer's far side too,
    // and at fig12_drift's first frame 13 % of face corners had a gradient normal facing away from
    // their face, which a renderer shades black. Summed face vectors agree with every face around
    // a vertex that does not fold back by more than 90 degrees.
    std::vector<openvdb::Vec3d> sums(mesh.points.size(), openvdb::Vec3d(0.0));
    const auto p = [&](unsigned i) { return openvdb::Vec3d(mesh.points[i]); };
    for (const auto& t : mesh.triangles) {
        const openvdb::Vec3d n = (p(t[1]) - p(t[0])).cross(p(t[2]) - p(t[0]));  // twice its area
        for (int k = 0; k < 3; ++k) sums[t[k]] += n;
    }
    for (const auto& q : mesh.quads) {
        const openvdb::Vec3d n = (p(q[2]) - p(q[0])).cross(p(q[3]) - p(q[1]));  // twice its area
        for (int k = 0; k < 4; ++k) sums[q[k]] += n;
    }
    mesh.normals.resize(mesh.points.size());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, mesh.points.size(), 1024),
                      [&](const tbb::blocked_range<size_t>& r) {
        LevelSetSampler sampler(grid);
        for (size_t i = r.begin(); i < r.end(); ++i) {
            const double length = sums[i].length();
            // A vertex whose faces cancel (a zero-area sliver) keeps the gradient's direction.
            const openvdb::Vec3d n = length > 0.0 ? sums[i] / length : sampler.normal(p(unsigned(i)));
            mesh.normals[i] = openvdb::Vec3f(n);
        }
    });
    return mesh;
}

openvdb::CoordBBox active_bounds(const openvdb::FloatGrid& grid)
{
    return grid.evalActiveVoxelBoundingBox();
}

double highest_surface_z(const openvdb::FloatGrid& grid)
{
    const openvdb::math::Transform& xform = grid.transform();
    openvdb::tree::LeafManager<const openvdb::FloatTree> leaves(grid.tree());
    return tbb::parallel_reduce(
        leaves.leafRange(), -std::numeric_limits<double>::infinity(),
        [&](const auto& range, double top) {
            for (auto leaf = range.begin(); leaf; ++leaf)
                for (auto v = leaf->cbeginValueOn(); v; ++v)
                    if (*v <= 0.0f) top = std::max(top, xform.indexToWorld(v.getCoord())[2] - double(*v));
            return top;
        },
        [](double a, double b) { return std::max(a, b); });
}

} // namespace snowpipe
