/// Bindings for simulation.h, transport.h (packages) and wind.h.
#include "arrays.h"
#include "drift_py.h"

#include "simulation.h"
#include "snow_grids.h"

#include <nanobind/stl/array.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

namespace nb = nanobind;
using namespace nb::literals;
using namespace snowpipe;
using snowpipe::py::Column;
using snowpipe::py::Rows3;

namespace {

nb::dict accounting_dict(const SnowSimulation& sim)
{
    const Accounting& a = sim.accounting();
    nb::dict d;
    d["packages_emitted"] = a.packages_emitted;
    d["packages_deposited"] = a.packages_deposited;
    d["packages_lost"] = a.packages_lost;
    d["packages_stuck"] = a.packages_stuck;
    d["packages_slid"] = a.packages_slid;
    d["packages_in_flight"] = sim.packages_in_flight();
    d["propagations"] = a.propagations;
    d["flushes"] = a.flushes;
    d["volume_emitted"] = a.volume_emitted;
    d["volume_deposited"] = a.volume_deposited;
    d["volume_lost"] = a.volume_lost;
    d["volume_unresolved"] = a.volume_unresolved;
    d["volume_slid"] = a.volume_slid;
    d["volume_drifted"] = a.volume_drifted;
    d["volume_in_flight"] = sim.volume_in_flight();
    return d;
}

// Packages as plain arrays for checkpoints: ints (id, kind | has_deposited << 8 | glide_steps << 16, steps,
// rng) and doubles
// (volume, position, velocity, flutter phase, flutter frequency, time).
nb::tuple packages_arrays(const SnowSimulation& sim)
{
    const std::vector<SnowPackage> packages = sim.packages();
    std::vector<uint64_t> ints;
    std::vector<double> reals;
    for (const auto& p : packages) {
        ints.insert(ints.end(), {p.id, uint64_t(p.kind) | (uint64_t(p.has_deposited) << 8) | (uint64_t(p.glide_steps) << 16), uint64_t(p.steps), p.rng_state});
        reals.insert(reals.end(), {p.volume_m3, p.flake.position[0], p.flake.position[1], p.flake.position[2],
                                   p.flake.velocity[0], p.flake.velocity[1], p.flake.velocity[2],
                                   p.flake.flutter_phase, p.flake.flutter_frequency, p.flake.time});
    }
    return nb::make_tuple(snowpipe::py::to_numpy(ints.data(), packages.size(), 4),
                          snowpipe::py::to_numpy(reals.data(), packages.size(), 10));
}

std::vector<SnowPackage> packages_from_arrays(
    nb::ndarray<const uint64_t, nb::shape<-1, 4>, nb::c_contig> ints,
    nb::ndarray<const double, nb::shape<-1, 10>, nb::c_contig> reals)
{
    if (ints.shape(0) != reals.shape(0)) throw nb::value_error("package arrays differ in length");
    std::vector<SnowPackage> out(ints.shape(0));
    for (size_t i = 0; i < out.size(); ++i) {
        SnowPackage& p = out[i];
        p.id = ints(i, 0);
        p.kind = static_cast<PackageKind>(ints(i, 1) & 0xff);
        p.has_deposited = static_cast<uint8_t>(ints(i, 1) >> 8);
        p.glide_steps = static_cast<uint16_t>(ints(i, 1) >> 16);
        p.steps = static_cast<uint32_t>(ints(i, 2));
        p.rng_state = ints(i, 3);
        p.volume_m3 = reals(i, 0);
        p.flake.position = openvdb::Vec3d(reals(i, 1), reals(i, 2), reals(i, 3));
        p.flake.velocity = openvdb::Vec3d(reals(i, 4), reals(i, 5), reals(i, 6));
        p.flake.flutter_phase = reals(i, 7);
        p.flake.flutter_frequency = reals(i, 8);
        p.flake.time = reals(i, 9);
    }
    return out;
}

/// An interrupter for the native core that lets Python's signal handlers run: on the thread that
/// called in (the main one), CPython runs them only when asked, and snowpipe's handler raises
/// Interrupted on the second SIGINT/SIGTERM. Sets @a stopped when one did.
std::function<bool()> python_signals(std::shared_ptr<bool> stopped)
{
    return [stopped] {
        if (*stopped) return true;
        nb::gil_scoped_acquire acquire;
        if (PyErr_CheckSignals() != 0) *stopped = true;
        return *stopped;
    };
}

/// Re-raise the Python exception a signal handler raised (or a plain KeyboardInterrupt).
[[noreturn]] void raise_interrupted()
{
    if (PyErr_Occurred()) throw nb::python_error();
    throw nb::builtin_exception(nb::exception_type::runtime_error, "the frame was interrupted");
}

} // namespace

void bind_simulation(nb::module_& m)
{
    nb::class_<WindField>(m, "WindField", "Air velocity field in the sim frame (m/s)")
        .def("velocity", [](const WindField& w, double x, double y, double z) {
            const openvdb::Vec3d v = w.velocity({x, y, z});
            return nb::make_tuple(v[0], v[1], v[2]);
        }, "x"_a, "y"_a, "z"_a)
        .def_prop_ro("max_speed", &WindField::max_speed);
    nb::class_<ConstantWind, WindField>(m, "ConstantWind", "The same velocity everywhere")
        .def("__init__", [](ConstantWind* self, double x, double y, double z) {
            new (self) ConstantWind(openvdb::Vec3d(x, y, z));
        }, "x"_a, "y"_a, "z"_a);

    nb::class_<SimulationSettings>(m, "SimulationSettings")
        .def(nb::init<>())
        .def_rw("voxel_size_m", &SimulationSettings::voxel_size_m)
        .def_rw("package_radius_m", &SimulationSettings::package_radius_m)
        .def_rw("temperature_c", &SimulationSettings::temperature_c)
        .def_rw("alpha", &SimulationSettings::alpha)
        .def_rw("snowfall_depth_m", &SimulationSettings::snowfall_depth_m)
        .def_rw("propagation_buffer", &SimulationSettings::propagation_buffer)
        .def_rw("seed", &SimulationSettings::seed)
        .def_rw("frame_count", &SimulationSettings::frame_count)
        .def_rw("fall_speed_mps", &SimulationSettings::fall_speed_mps)
        .def_rw("localized_renormalization", &SimulationSettings::localized_renormalization)
        .def_rw("deposit_height_voxels", &SimulationSettings::deposit_height_voxels)
        .def_rw("min_remainder_fraction", &SimulationSettings::min_remainder_fraction)
        .def_rw("settle_iterations", &SimulationSettings::settle_iterations)
        .def_rw("repose_rounds", &SimulationSettings::repose_rounds)
        .def_rw("sheet_half_thickness_voxels", &SimulationSettings::sheet_half_thickness_voxels)
        .def_rw("drift", &SimulationSettings::drift);

    m.def("plan_emission", [](const SimulationSettings& s, std::array<double, 3> lo, std::array<double, 3> hi,
                              std::array<double, 3> wind) {
        const EmissionPlan p = plan_emission(
            s, openvdb::BBoxd(openvdb::Vec3d(lo[0], lo[1], lo[2]), openvdb::Vec3d(hi[0], hi[1], hi[2])),
            openvdb::Vec3d(wind[0], wind[1], wind[2]));
        nb::dict d;
        d["patch"] = nb::make_tuple(p.patch.lo[0], p.patch.lo[1], p.patch.hi[0], p.patch.hi[1], p.patch.z);
        d["patch_area_m2"] = p.patch.area();
        d["half_width_voxels"] = p.half_width_voxels;
        d["package_volume_m3"] = p.package_volume_m3;
        d["total_packages"] = p.total_packages;
        return d;
    }, "settings"_a, "bounds_min_m"_a, "bounds_max_m"_a, "wind_mps"_a,
       "What SnowSimulation would emit over this bound (sim frame, metres) in this far-field wind (m/s): "
       "patch (lo_x, lo_y, hi_x, hi_y, z), patch_area_m2, half_width_voxels, package_volume_m3, total_packages");

    nb::class_<SnowSimulation> simulation(m, "SnowSimulation", "Dual level sets + snow packages for one shot");
    snowpipe::py::bind_snow_grids<SnowSimulation>(simulation)
        .def("__init__", [](SnowSimulation* self, const SimulationSettings& settings,
                            const Rows3<double>& points, const Rows3<int32_t>& triangles,
                            const Column<uint8_t>& receive, std::shared_ptr<WindField> wind) {
            const auto xs = snowpipe::py::to_points(points);
            const auto tris = snowpipe::py::to_triangles(triangles);
            std::vector<uint8_t> flags(receive.data(), receive.data() + receive.shape(0));
            // A fluid's initial solve runs in here (20 s on fig12): it polls Python's signals too.
            const auto stopped = std::make_shared<bool>(false);
            if (wind) wind->set_interrupter(python_signals(stopped));
            {
                nb::gil_scoped_release release;
                new (self) SnowSimulation(settings, xs, tris, flags, wind);
            }
            if (wind) wind->set_interrupter(nullptr);
            if (*stopped) {
                self->~SnowSimulation();
                raise_interrupted();
            }
        }, "settings"_a, "points"_a, "triangles"_a, "receive"_a, "wind"_a.none())
        .def("simulate_frame", [](SnowSimulation& sim) {
            FrameTimings t;
            sim.set_interrupter(python_signals(std::make_shared<bool>(false)));
            try {
                nb::gil_scoped_release release;
                t = sim.simulate_frame();
            } catch (const SimulationInterrupted&) {
                sim.set_interrupter(nullptr);
                raise_interrupted();
            }
            sim.set_interrupter(nullptr);
            nb::dict d;
            d["trace"] = t.trace_s;
            d["deposit"] = t.deposit_s;
            d["renormalize"] = t.renormalize_s;
            d["wind"] = t.wind_s;
            d["drift"] = t.drift_s;
            return d;
        }, "Emit this frame's packages and trace them all; returns wall seconds per phase")
        .def("accounting", &accounting_dict)
        .def("last_drift", [](const SnowSimulation& s) { return snowpipe::py::drift_frame_dict(s.last_drift()); },
             "The last frame's drifting snow: volumes (m^3), u* range (m/s), top-view depth change (m)")
        .def_prop_ro("initial_wind_s", &SnowSimulation::initial_wind_s,
                     "seconds construction spent in the wind's first update_solids (a fluid's initial solve)")
        .def_prop_ro("package_volume", &SnowSimulation::package_volume, "m^3 of snow one wind package carries")
        .def("packages_for_frame", &SnowSimulation::packages_for_frame, "frame_index"_a)
        .def_prop_ro("emission_patch", [](const SnowSimulation& s) {
            const EmissionPatch& p = s.emission_patch();
            return nb::make_tuple(p.lo[0], p.lo[1], p.hi[0], p.hi[1], p.z);
        })
        .def("packages", &packages_arrays)
        .def_prop_ro("next_package_id", &SnowSimulation::next_package_id)
        .def("restore", [](SnowSimulation& sim, std::shared_ptr<openvdb::FloatGrid> phi_dynamic,
                           nb::ndarray<const uint64_t, nb::shape<-1, 4>, nb::c_contig> ints,
                           nb::ndarray<const double, nb::shape<-1, 10>, nb::c_contig> reals,
                           nb::dict accounting, int frames_done, uint64_t next_id) {
            Accounting a;
            a.packages_emitted = nb::cast<uint64_t>(accounting["packages_emitted"]);
            a.packages_deposited = nb::cast<uint64_t>(accounting["packages_deposited"]);
            a.packages_lost = nb::cast<uint64_t>(accounting["packages_lost"]);
            a.packages_stuck = nb::cast<uint64_t>(accounting["packages_stuck"]);
            a.packages_slid = nb::cast<uint64_t>(accounting["packages_slid"]);
            a.propagations = nb::cast<uint64_t>(accounting["propagations"]);
            a.flushes = nb::cast<uint64_t>(accounting["flushes"]);
            a.volume_emitted = nb::cast<double>(accounting["volume_emitted"]);
            a.volume_deposited = nb::cast<double>(accounting["volume_deposited"]);
            a.volume_lost = nb::cast<double>(accounting["volume_lost"]);
            a.volume_unresolved = nb::cast<double>(accounting["volume_unresolved"]);
            a.volume_slid = nb::cast<double>(accounting["volume_slid"]);
            a.volume_drifted = nb::cast<double>(accounting["volume_drifted"]);
            sim.restore(phi_dynamic->deepCopy(), packages_from_arrays(ints, reals), a, frames_done, next_id);
        }, "phi_dynamic"_a, "package_ints"_a, "package_reals"_a, "accounting"_a, "frames_done"_a, "next_id"_a);
}
