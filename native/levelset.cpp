#include "levelset.h"

#include <openvdb/tools/LevelSetMeasure.h>
#include <openvdb/tools/VolumeToMesh.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <cmath>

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
                                       double min_thickness_m)
{
    openvdb::FloatGrid::Ptr snow = phi_dynamic.deepCopy();
    snow->setName("snow");
    snow->tree().topologyUnion(phi_static.tree());
    const float offset = static_cast<float>(min_thickness_m);
    openvdb::tree::LeafManager<openvdb::FloatTree> leaves(snow->tree());
    tbb::parallel_for(leaves.leafRange(), [&](const auto& range) {
        auto static_acc = phi_static.getConstAccessor();
        for (auto leaf = range.begin(); leaf; ++leaf) {
            for (auto it = leaf->beginValueOn(); it; ++it) {
                const float solid = static_acc.getValue(it.getCoord());
                it.setValue(std::max(*it, offset - solid));
            }
        }
    });
    return snow;
}

double level_set_volume(const openvdb::FloatGrid& grid)
{
    if (grid.tree().activeVoxelCount() == 0) return 0.0;
    return openvdb::tools::levelSetVolume(grid, /*useWorldSpace=*/true);
}

SurfaceMesh mesh_level_set(const openvdb::FloatGrid& grid)
{
    SurfaceMesh mesh;
    if (grid.tree().activeVoxelCount() == 0) return mesh;
    std::vector<openvdb::Vec3s> points;
    std::vector<openvdb::Vec3I> triangles;
    std::vector<openvdb::Vec4I> quads;
    openvdb::tools::volumeToMesh(grid, points, triangles, quads, /*isovalue=*/0.0,
                                 /*adaptivity=*/0.0, /*relaxDisorientedTriangles=*/true);
    // volumeToMesh winds faces inward; published meshes face out.
    for (auto& t : triangles) std::swap(t[0], t[2]);
    for (auto& q : quads) std::swap(q[1], q[3]);
    mesh.points.assign(points.begin(), points.end());
    mesh.triangles = std::move(triangles);
    mesh.quads = std::move(quads);
    mesh.normals.resize(mesh.points.size());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, mesh.points.size(), 1024),
                      [&](const tbb::blocked_range<size_t>& r) {
        LevelSetSampler sampler(grid);
        for (size_t i = r.begin(); i < r.end(); ++i) {
            openvdb::Vec3d n = sampler.normal(openvdb::Vec3d(mesh.points[i]));
            mesh.normals[i] = openvdb::Vec3f(n);
        }
    });
    return mesh;
}

openvdb::CoordBBox active_bounds(const openvdb::FloatGrid& grid)
{
    return grid.evalActiveVoxelBoundingBox();
}

} // namespace snowpipe
