/// Bindings for exposure.h (the exposure method) and floors.h.
#include "arrays.h"

#include "exposure.h"
#include "snow_grids.h"

#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/tuple.h>

namespace nb = nanobind;
using namespace nb::literals;
using namespace snowpipe;
using snowpipe::py::Column;
using snowpipe::py::Rows3;

namespace {

nb::dict totals_dict(const ExposureSnow& snow)
{
    // Frame i of n holds i/n of everything (the volumes are the frame's, like the packages').
    const ExposureTotals& t = snow.totals();
    const double share = snow.frame_share();
    nb::dict d;
    d["volume_caught"] = share * t.caught;
    d["volume_deposited"] = share * t.deposited;
    d["volume_moved"] = share * t.moved;
    d["volume_lost_off_scene"] = share * t.lost_off_scene;
    d["volume_unresolved"] = share * t.unresolved;
    d["floor_samples"] = t.floor_samples;
    d["wall_samples"] = t.wall_samples;
    d["rays"] = t.rays;
    d["slope_excess_m"] = t.slope_excess_m;
    return d;
}

// (points (N,3) metres, final depth (N,) metres, holding (N,) uint8, ceiling (N,) metres) per floor.
nb::tuple floors_arrays(const ExposureSnow& snow)
{
    const FloorSet& floors = snow.floors();
    const std::vector<double>& depth = snow.final_depth();
    std::vector<double> points(3 * floors.size()), depths(floors.size(), 0.0), ceilings(floors.size());
    std::vector<uint8_t> holding(floors.size());
    for (size_t f = 0; f < floors.size(); ++f) {
        const openvdb::Vec3d x = floors.point(f);
        for (int k = 0; k < 3; ++k) points[3 * f + k] = x[k];
        if (f < depth.size()) depths[f] = depth[f];
        holding[f] = floors[f].holding() ? 1 : 0;
        ceilings[f] = floors[f].ceiling;
    }
    return nb::make_tuple(snowpipe::py::to_numpy(points.data(), floors.size(), 3),
                          snowpipe::py::to_numpy(depths.data(), floors.size(), 0),
                          snowpipe::py::to_numpy(holding.data(), floors.size(), 0),
                          snowpipe::py::to_numpy(ceilings.data(), floors.size(), 0));
}

} // namespace

void bind_exposure(nb::module_& m)
{
    nb::class_<ExposureSettings>(m, "ExposureSettings")
        .def(nb::init<>())
        .def_rw("voxel_size_m", &ExposureSettings::voxel_size_m)
        .def_rw("temperature_c", &ExposureSettings::temperature_c)
        .def_rw("snowfall_depth_m", &ExposureSettings::snowfall_depth_m)
        .def_rw("spread_deg", &ExposureSettings::spread_deg)
        .def_prop_rw("wind_mps",
            [](const ExposureSettings& s) { return nb::make_tuple(s.wind_mps[0], s.wind_mps[1], s.wind_mps[2]); },
            [](ExposureSettings& s, std::tuple<double, double, double> v) {
                s.wind_mps = openvdb::Vec3d(std::get<0>(v), std::get<1>(v), std::get<2>(v));
            }, "the constant wind (m/s, sim frame)")
        .def_rw("fall_speed_mps", &ExposureSettings::fall_speed_mps)
        .def_rw("seed", &ExposureSettings::seed)
        .def_rw("frame_count", &ExposureSettings::frame_count)
        .def_rw("rays_per_sample", &ExposureSettings::rays_per_sample)
        .def_rw("smoothing_passes", &ExposureSettings::smoothing_passes)
        .def_rw("half_width_voxels", &ExposureSettings::half_width_voxels)
        .def_rw("sheet_half_thickness_voxels", &ExposureSettings::sheet_half_thickness_voxels);

    nb::class_<ExposureSnow> exposure(m, "ExposureSnow", "The exposure method's snow for one shot (exposure.h)");
    snowpipe::py::bind_snow_grids<ExposureSnow>(exposure)
        .def("__init__", [](ExposureSnow* self, const ExposureSettings& settings, const Rows3<double>& points,
                            const Rows3<int32_t>& triangles, const Column<uint8_t>& receive) {
            const auto xs = snowpipe::py::to_points(points);
            const auto tris = snowpipe::py::to_triangles(triangles);
            std::vector<uint8_t> flags(receive.data(), receive.data() + receive.shape(0));
            nb::gil_scoped_release release;
            new (self) ExposureSnow(settings, xs, tris, flags);
        }, "settings"_a, "points"_a, "triangles"_a, "receive"_a)
        .def("simulate_frame", [](ExposureSnow& snow) {
            ExposureTimings t;
            {
                nb::gil_scoped_release release;
                t = snow.simulate_frame();
            }
            nb::dict d;
            d["exposure"] = t.exposure_s;
            d["level_set"] = t.level_set_s;
            return d;
        }, "Advance one frame (the first computes the final depth); returns wall seconds per phase")
        .def("restore", [](ExposureSnow& snow, int frames_done) {
            nb::gil_scoped_release release;
            snow.restore(frames_done);
        }, "frames_done"_a)
        .def("totals", &totals_dict, "Where the snowfall went so far, m^3, and the sample and ray counts")
        .def("floors", &floors_arrays, "(points, final depth, holding, ceiling) per floor: metres, sim frame; ceiling inf under open sky")
        .def_prop_ro("snowfall_direction", [](const ExposureSnow& s) {
            const openvdb::Vec3d& d = s.snowfall_direction();
            return nb::make_tuple(d[0], d[1], d[2]);
        }, "unit vector the snow travels along (sim frame)");
}
