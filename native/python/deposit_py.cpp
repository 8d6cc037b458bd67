/// Bindings for deposit.h: the paper's closed forms and one shot's SnowDeposition.
#include "arrays.h"

#include "deposit.h"

#include <nanobind/stl/array.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/tuple.h>

namespace nb = nanobind;
using namespace nb::literals;
using namespace snowpipe;

namespace {
openvdb::Vec3d vec(const std::array<double, 3>& a) { return {a[0], a[1], a[2]}; }
nb::tuple tuple3(const openvdb::Vec3d& v) { return nb::make_tuple(v[0], v[1], v[2]); }
} // namespace

void bind_deposit(nb::module_& m)
{
    m.def("angle_of_repose", &angle_of_repose, "temperature_c"_a,
          "theta_AOR in degrees for a temperature in [-35, 0] C (paper 4.1)");
    m.def("shape_volume_coefficient", &shape_volume_coefficient, "alpha"_a);
    m.def("shape_function", &shape_function, "d"_a, "h"_a, "r"_a, "alpha"_a);
    m.def("stable_height", &stable_height, "theta_deg"_a, "theta_aor_deg"_a, "r"_a);
    m.def("shape_volume", &shape_volume, "h"_a, "r"_a, "alpha"_a);

    nb::class_<DepositSettings>(m, "DepositSettings")
        .def(nb::init<>())
        .def_rw("angle_of_repose_deg", &DepositSettings::angle_of_repose_deg)
        .def_rw("package_radius_m", &DepositSettings::package_radius_m)
        .def_rw("deposit_height_m", &DepositSettings::deposit_height_m)
        .def_rw("alpha", &DepositSettings::alpha)
        .def_rw("min_remainder_fraction", &DepositSettings::min_remainder_fraction)
        .def_rw("max_propagations_per_site", &DepositSettings::max_propagations_per_site);

    nb::class_<SnowDeposition>(m, "SnowDeposition",
        "Stability, the site search and the conforming propagation (paper 4.1, 4.4, 4.5)")
        .def(nb::init<const DepositSettings&>(), "settings"_a)
        .def_prop_ro("package_volume", &SnowDeposition::package_volume, "m^3 one wind package carries")
        .def("find_site", [](const SnowDeposition& d, const openvdb::FloatGrid& phi, std::array<double, 3> x_s) {
            const LevelSetSampler sampler(phi);
            const DepositSite s = d.find_site(sampler, vec(x_s), ReceiveTest());
            return nb::make_tuple(s.accepted, tuple3(s.point), tuple3(s.normal), s.stable_height);
        }, "phi_dynamic"_a, "x_s"_a, "(accepted, x_s, normal, h_AOR) for a slide package at surface point x_s")
        .def("deposit", [](const SnowDeposition& d, openvdb::FloatGrid& phi, std::array<double, 3> x_s,
                           double volume_m3) {
            const LevelSetSampler sampler(phi);
            const DepositSite site = d.find_site(sampler, vec(x_s), ReceiveTest());
            openvdb::MaskGrid changed(false);
            const DepositOutcome o = d.deposit(phi, site, volume_m3, nullptr, changed);
            nb::dict out;
            out["accepted"] = site.accepted;
            out["deposited_m3"] = o.deposited_m3;
            out["remainder_m3"] = o.remainder_m3;
            out["propagations"] = o.propagations;
            out["remainder_moves"] = o.remainder_moves;
            out["next_position"] = tuple3(o.next_position);
            out["glide_steps"] = o.glide_steps;
            out["changed_voxels"] = changed.activeVoxelCount();
            return out;
        }, "phi_dynamic"_a, "x_s"_a, "volume_m3"_a,
           "Deposit volume_m3 at the site for surface point x_s, in place (not renormalized)");
}
