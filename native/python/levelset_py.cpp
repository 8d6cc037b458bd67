/// Bindings for levelset.h, scan_convert.h, deposit.h (the pure functions) and vdb_io.h.
#include "arrays.h"

#include "fluid.h"
#include "levelset.h"
#include "scan_convert.h"
#include "vdb_io.h"

#include <nanobind/stl/array.h>
#include <nanobind/stl/map.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <cmath>
#include <limits>
#include <unordered_map>

namespace nb = nanobind;
using namespace nb::literals;
using namespace snowpipe;
using snowpipe::py::Rows3;

namespace {

nb::ndarray<nb::numpy, double> sample_grid(const openvdb::FloatGrid& grid, const Rows3<double>& points)
{
    std::vector<double> values(points.shape(0));
    const std::vector<openvdb::Vec3d> xs = snowpipe::py::to_points(points);
    {
        nb::gil_scoped_release release;
        tbb::parallel_for(tbb::blocked_range<size_t>(0, xs.size(), 256), [&](const auto& r) {
            LevelSetSampler sampler(grid);
            for (size_t i = r.begin(); i < r.end(); ++i) values[i] = sampler.value(xs[i]);
        });
    }
    return snowpipe::py::to_numpy(values.data(), values.size(), 0);
}

// For each leaf-wide column of a level set, the highest voxel that is not the outside
// background: a leaf's, or an inside tile's (a level set's interior lies under its band's
// leaves, but a tile costs nothing to count). Above it every value is the background.
class ColumnCeilings {
public:
    explicit ColumnCeilings(const openvdb::FloatGrid& grid) : m_grid(grid)
    {
        for (auto leaf = grid.tree().cbeginLeaf(); leaf; ++leaf) raise(leaf->getNodeBoundingBox());
        auto it = grid.tree().cbeginValueAll();
        it.setMaxDepth(openvdb::FloatTree::ValueAllCIter::LEAF_DEPTH - 1);  // tiles only
        for (; it; ++it)
            if (it.isValueOn() || *it < 0.0f) raise(it.getBoundingBox());
    }
    /// A height (metres) above every non-background voxel whose value the trilinear phi at
    /// (x, y) reads; -infinity when there is none.
    double above(double x, double y) const
    {
        const openvdb::Vec3d ijk = m_grid.transform().worldToIndex(openvdb::Vec3d(x, y, 0.0));
        const int i0 = int(std::floor(ijk[0])), j0 = int(std::floor(ijk[1]));
        int top = std::numeric_limits<int>::min();
        for (int i = i0; i <= i0 + 1; ++i)
            for (int j = j0; j <= j0 + 1; ++j) {
                const auto found = m_top.find(key(i & ~kMask, j & ~kMask));
                if (found != m_top.end()) top = std::max(top, found->second);
            }
        if (top == std::numeric_limits<int>::min()) return -std::numeric_limits<double>::infinity();
        return m_grid.transform().indexToWorld(openvdb::Vec3d(ijk[0], ijk[1], top + 2.0))[2];
    }

private:
    static constexpr int kMask = int(openvdb::FloatTree::LeafNodeType::DIM) - 1;
    static uint64_t key(int i, int j) { return (uint64_t(uint32_t(i)) << 32) | uint32_t(j); }
    void raise(const openvdb::CoordBBox& box)
    {
        for (int i = box.min().x() & ~kMask; i <= box.max().x(); i += kMask + 1)
            for (int j = box.min().y() & ~kMask; j <= box.max().y(); j += kMask + 1) {
                auto [it, inserted] = m_top.emplace(key(i, j), box.max().z());
                if (!inserted) it->second = std::max(it->second, box.max().z());
            }
    }
    const openvdb::FloatGrid& m_grid;
    std::unordered_map<uint64_t, int> m_top;
};

// Highest z in [z_low, z_high] where phi crosses from outside (> 0) to inside, per (x, y);
// NaN where the column never enters the solid. Marches down by 0.9 phi (phi is at most the
// distance to the nearest surface, so no surface is stepped over) but at least half a voxel,
// then bisects until the crossing is bracketed within one voxel cell, where the trilinear phi
// is linear in z, and solves that line: the empty air above a scene costs a few steps, not one
// per half voxel, and the crossing a few samples, not thirty.
nb::ndarray<nb::numpy, double> top_heights(const openvdb::FloatGrid& grid,
                                           nb::ndarray<const double, nb::shape<-1, 2>, nb::c_contig> xy,
                                           double z_low, double z_high)
{
    const size_t n = xy.shape(0);
    std::vector<double> out(n, std::nan(""));
    std::vector<openvdb::Vec2d> columns(n);
    for (size_t i = 0; i < n; ++i) columns[i] = openvdb::Vec2d(xy(i, 0), xy(i, 1));
    {
        nb::gil_scoped_release release;
        const ColumnCeilings ceilings(grid);
        tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 64), [&](const auto& r) {
            LevelSetSampler sampler(grid);
            const double step = 0.5 * sampler.voxel_size();
            for (size_t i = r.begin(); i < r.end(); ++i) {
                const auto at = [&](double z) { return sampler.value({columns[i][0], columns[i][1], z}); };
                // Above the column's last leaf phi is the background: no crossing to find there.
                const double z_start = std::min(z_high, ceilings.above(columns[i][0], columns[i][1]));
                if (!(z_start >= z_low)) continue;
                double z_prev = z_start, phi_prev = at(z_start);
                for (double z = z_start - std::max(step, 0.9 * phi_prev); z >= z_low;
                     z -= std::max(step, 0.9 * phi_prev)) {
                    const double phi = at(z);
                    if (phi_prev > 0.0 && phi <= 0.0) {
                        double lo = z, hi = z_prev, phi_lo = phi, phi_hi = phi_prev;
                        const auto index_z = [&](double zz) {
                            return grid.transform().worldToIndex(openvdb::Vec3d(columns[i][0], columns[i][1], zz))[2];
                        };
                        // Linear on [lo, hi] once no voxel centre (integer index z) lies strictly inside.
                        for (int k = 0; k < 60 && std::floor(index_z(lo)) + 1.0 < index_z(hi); ++k) {
                            const double mid = 0.5 * (lo + hi), phi_mid = at(mid);
                            if (phi_mid > 0.0) { hi = mid; phi_hi = phi_mid; } else { lo = mid; phi_lo = phi_mid; }
                        }
                        out[i] = hi - phi_hi * (hi - lo) / (phi_hi - phi_lo);
                        break;
                    }
                    z_prev = z;
                    phi_prev = phi;
                }
            }
        });
    }
    return snowpipe::py::to_numpy(out.data(), out.size(), 0);
}

nb::tuple mesh_arrays(const openvdb::FloatGrid& grid, double adaptivity)
{
    if (!(adaptivity >= 0.0 && adaptivity <= 1.0))
        throw nb::value_error("mesh adaptivity must be in [0, 1]");
    SurfaceMesh mesh;
    {
        nb::gil_scoped_release release;
        mesh = mesh_level_set(grid, adaptivity);
    }
    return nb::make_tuple(
        snowpipe::py::to_numpy(reinterpret_cast<const float*>(mesh.points.data()), mesh.points.size(), 3),
        snowpipe::py::to_numpy(reinterpret_cast<const float*>(mesh.normals.data()), mesh.normals.size(), 3),
        snowpipe::py::to_numpy(reinterpret_cast<const uint32_t*>(mesh.triangles.data()), mesh.triangles.size(), 3),
        snowpipe::py::to_numpy(reinterpret_cast<const uint32_t*>(mesh.quads.data()), mesh.quads.size(), 4));
}

openvdb::Mat4d to_mat4(nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig> m)
{
    openvdb::Mat4d out;
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) out(i, j) = m(i, j);
    return out;
}

} // namespace

void bind_levelset(nb::module_& m)
{
    nb::class_<openvdb::FloatGrid>(m, "LevelSet",
        "A narrow-band level set (OpenVDB FloatGrid); world space is the sim frame, metres")
        .def_prop_ro("name", [](const openvdb::FloatGrid& g) { return g.getName(); })
        .def_prop_ro("voxel_size", [](const openvdb::FloatGrid& g) { return g.voxelSize()[0]; })
        .def_prop_ro("background", [](const openvdb::FloatGrid& g) { return g.background(); })
        .def_prop_ro("active_voxel_count", [](const openvdb::FloatGrid& g) { return g.activeVoxelCount(); })
        .def("memory_bytes", [](const openvdb::FloatGrid& g) { return g.memUsage(); })
        .def("copy", [](const openvdb::FloatGrid& g) {
            nb::gil_scoped_release release;
            return std::shared_ptr<openvdb::FloatGrid>(g.deepCopy());
        }, "A deep copy")
        .def("narrowed", [](const openvdb::FloatGrid& g, int half_width_voxels) {
            if (half_width_voxels < 1) throw nb::value_error("half_width_voxels must be at least 1");
            nb::gil_scoped_release release;
            openvdb::FloatGrid::Ptr copy = g.deepCopy();
            restrict_band(*copy, half_width_voxels);
            return std::shared_ptr<openvdb::FloatGrid>(copy);
        }, "half_width_voxels"_a, "A copy whose band is at most half_width_voxels wide (restrict_band)")
        .def("sample", &sample_grid, "points"_a, "Trilinear phi at (N,3) points, metres")
        .def("volume", [](const openvdb::FloatGrid& g) { nb::gil_scoped_release r; return level_set_volume(g); },
             "Enclosed volume, m^3 (tools::LevelSetMeasure)")
        .def("inside_volume", [](const openvdb::FloatGrid& g) { nb::gil_scoped_release r; return inside_volume(g); },
             "Volume, m^3, the voxels hold by their inside fractions (the deposits' estimator)")
        .def("mesh", &mesh_arrays, "adaptivity"_a = 0.0,
             "(points, normals, triangles, quads) of the zero level set, wound outward; adaptivity in [0, 1] "
             "merges voxels where the surface is flat (volumeToMesh)")
        .def("top_heights", &top_heights, "xy"_a, "z_low"_a, "z_high"_a)
        .def("world_bounds", [](const openvdb::FloatGrid& g) {
            const openvdb::CoordBBox b = g.evalActiveVoxelBoundingBox();
            const openvdb::Vec3d lo = g.transform().indexToWorld(b.min()), hi = g.transform().indexToWorld(b.max());
            return nb::make_tuple(nb::make_tuple(lo[0], lo[1], lo[2]), nb::make_tuple(hi[0], hi[1], hi[2]));
        });

    m.def("narrow_band_half_width", &narrow_band_half_width, "package_radius_m"_a, "voxel_size_m"_a);

    m.def("scan_convert", [](const Rows3<double>& points, const Rows3<int32_t>& triangles,
                             double voxel_size_m, int half_width_voxels, double sheet_half_thickness_m) {
        const auto xs = snowpipe::py::to_points(points);
        const auto tris = snowpipe::py::to_triangles(triangles);
        ScanConversion scan;
        {
            nb::gil_scoped_release release;
            scan = scan_convert(xs, tris, voxel_size_m, half_width_voxels, sheet_half_thickness_m);
        }
        return nb::make_tuple(std::shared_ptr<openvdb::FloatGrid>(scan.phi_static),
                              scan.volume_components, scan.sheet_components, scan.reoriented_triangles);
    }, "points"_a, "triangles"_a, "voxel_size_m"_a, "half_width_voxels"_a, "sheet_half_thickness_m"_a,
       "Mesh -> (phi_static, volume_components, sheet_components, reoriented_triangles)");

    // A frame's wind, taken when the frame ends: the publish of frame i runs while frame i + 1
    // re-solves the fluid, so it writes this copy, not the live solver.
    nb::class_<openvdb::Vec3fGrid>(m, "VectorGrid", "A Vec3f grid (stage_wind_grid), only to write")
        .def_prop_ro("active_voxel_count", [](const openvdb::Vec3fGrid& g) { return g.activeVoxelCount(); });
    m.def("stage_wind_grid", [](const FluidWind& wind,
                                nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig> sim_to_stage) {
        const openvdb::Mat4d matrix = to_mat4(sim_to_stage);
        nb::gil_scoped_release release;
        return std::shared_ptr<openvdb::Vec3fGrid>(stage_wind_grid(wind.solver(), matrix));
    }, "wind"_a, "sim_to_stage"_a,
       "The fluid's cell-centred velocity as the Vec3f grid 'wind', in stage units per second and axes");

    m.def("write_vdb", [](const std::string& path, std::vector<std::shared_ptr<openvdb::FloatGrid>> grids,
                          std::vector<std::string> names, std::map<std::string, std::string> metadata,
                          nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig> sim_to_stage,
                          double value_scale, std::shared_ptr<openvdb::Vec3fGrid> wind, bool half_float) {
        if (grids.size() != names.size()) throw nb::value_error("one name per grid");
        std::vector<openvdb::FloatGrid::ConstPtr> renamed;
        for (size_t i = 0; i < grids.size(); ++i) {
            openvdb::FloatGrid::Ptr g = grids[i]->copy();
            g->setName(names[i]);
            g->setGridClass(openvdb::GRID_LEVEL_SET);
            renamed.push_back(g);
        }
        const openvdb::Mat4d matrix = to_mat4(sim_to_stage);
        nb::gil_scoped_release release;
        openvdb::GridPtrVec stage_grids;
        if (wind) stage_grids.push_back(wind);
        write_vdb(path, renamed, metadata, matrix, value_scale, stage_grids, half_float);
    }, "path"_a, "grids"_a, "names"_a, "metadata"_a, "sim_to_stage"_a, "value_scale"_a,
       "wind"_a.none() = nb::none(), "half_float"_a = false,
       "Write level-set grids (renamed to names) in stage space, and a stage_wind_grid as the Vec3f "
       "grid 'wind'; half_float stores the level sets as 16-bit halves.");

    m.def("read_vdb_grid", [](const std::string& path, const std::string& name, double voxel_size_m,
                              double value_scale) {
        return std::shared_ptr<openvdb::FloatGrid>(
            read_vdb_grid(path, name, *make_transform(voxel_size_m), value_scale));
    }, "path"_a, "name"_a, "voxel_size_m"_a, "value_scale"_a);
    m.def("read_vdb_metadata", &read_vdb_metadata, "path"_a);
    m.def("vdb_grid_names", &vdb_grid_names, "path"_a);
}
