/// Bindings for drift.h: the settings, the cited formulas, and a frame's record as a dict.
#include "arrays.h"
#include "drift_py.h"

#include <nanobind/nanobind.h>

namespace nb = nanobind;
using namespace nb::literals;
using namespace snowpipe;

namespace snowpipe::py {

nb::dict drift_frame_dict(const DriftFrame& f)
{
    nb::dict d;
    d["active"] = f.active;
    d["eroded_m3"] = f.eroded_m3;
    d["deposited_m3"] = f.deposited_m3;
    d["inflow_m3"] = f.inflow_m3;
    d["outflow_m3"] = f.outflow_m3;
    d["in_transit_m3"] = f.in_transit_m3;
    d["applied_m3"] = f.applied_m3;
    d["u_star_min_mps"] = f.u_star_min_mps;
    d["u_star_max_mps"] = f.u_star_max_mps;
    d["iterations"] = f.iterations;
    d["column_origin"] = nb::make_tuple(f.i0, f.j0);
    // (ny, nx): row = y, column = x, as the depth maps are laid out.
    const size_t ny = f.depth_change_m.empty() ? 0 : size_t(f.ny);
    d["depth_change_m"] = to_numpy(f.depth_change_m.data(), ny, ny ? size_t(f.nx) : 0);
    d["friction_velocity_mps"] = to_numpy(f.friction_velocity_mps.data(), ny, ny ? size_t(f.nx) : 0);
    return d;
}

} // namespace snowpipe::py

void bind_drift(nb::module_& m)
{
    nb::class_<DriftSettings>(m, "DriftSettings", "drift.h: drifting snow (saltation) settings, SI units")
        .def(nb::init<>())
        .def_rw("enabled", &DriftSettings::enabled)
        .def_rw("threshold_friction_velocity_mps", &DriftSettings::threshold_friction_velocity_mps)
        .def_rw("roughness_m", &DriftSettings::roughness_m)
        .def_rw("erosion_coefficient", &DriftSettings::erosion_coefficient)
        .def_rw("snow_density_kgm3", &DriftSettings::snow_density_kgm3)
        .def_rw("air_density_kgm3", &DriftSettings::air_density_kgm3)
        .def_rw("frame_duration_s", &DriftSettings::frame_duration_s)
        .def_rw("uniform_wind_height_m", &DriftSettings::uniform_wind_height_m);
    m.def("li_pomeroy_threshold", &li_pomeroy_threshold, "temperature_c"_a, "z0_m"_a,
          "u*t (m/s) of dry snow from Li & Pomeroy 1997's 10 m threshold wind, by the log law");
    m.def("equilibrium_flux", &equilibrium_flux, "u_star"_a, "u_star_t"_a, "air_density_kgm3"_a,
          "Pomeroy & Gray 1990's saltation flux Q(u*), kg/m/s");
    m.def("saltation_height", &saltation_height, "u_star"_a, "Pomeroy & Male 1992's layer height, m");
    m.def("air_density", &air_density, "temperature_c"_a, "dry air at 101325 Pa, kg/m^3");
}
