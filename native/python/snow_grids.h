/// @file python/snow_grids.h
/// @brief The bindings both snow classes share (SnowSimulation, ExposureSnow): their grids, the
/// measured volume and the numbers the frame loop logs, so the Python frame loop reads either.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/vector.h>
#include <openvdb/openvdb.h>

#include <memory>

namespace snowpipe::py {

namespace nb = nanobind;

/// Adds phi_static, phi_dynamic (a copy), phi_snow(), snow_volume(), frames_done,
/// angle_of_repose_deg, half_width_voxels, volume_components, sheet_components and
/// reoriented_triangles to @a cls.
/// @a Snow needs scan(), phi_dynamic(), phi_snow(), snow_volume(), frames_done(),
/// angle_of_repose_deg() and half_width_voxels().
template <typename Snow, typename Class>
Class& bind_snow_grids(Class& cls)
{
    cls.def_prop_ro("frames_done", &Snow::frames_done)
        .def_prop_ro("angle_of_repose_deg", &Snow::angle_of_repose_deg)
        .def_prop_ro("half_width_voxels", &Snow::half_width_voxels)
        .def_prop_ro("volume_components", [](const Snow& s) { return s.scan().volume_components; })
        .def_prop_ro("sheet_components", [](const Snow& s) { return s.scan().sheet_components; })
        .def_prop_ro("reoriented_triangles", [](const Snow& s) { return s.scan().reoriented_triangles; },
                     "Input triangles turned to wind as their closed component's others do")
        .def_prop_ro("phi_static", [](const Snow& s) {
            return std::const_pointer_cast<openvdb::FloatGrid>(s.scan().phi_static);
        })
        .def_prop_ro("phi_dynamic", [](const Snow& s) {
            nb::gil_scoped_release release;
            return std::shared_ptr<openvdb::FloatGrid>(s.phi_dynamic().deepCopy());
        }, "A copy of phi_dynamic (the simulation keeps changing its own)")
        .def("phi_snow", [](const Snow& s, double cover_thickness_voxels, int half_width_voxels,
                            const openvdb::FloatGrid* phi_dynamic) {
            nb::gil_scoped_release release;
            return std::shared_ptr<openvdb::FloatGrid>(
                s.phi_snow(cover_thickness_voxels, half_width_voxels, phi_dynamic));
        }, nb::arg("cover_thickness_voxels") = 0.0, nb::arg("half_width_voxels") = 0,
           nb::arg("phi_dynamic").none() = nb::none(),
           "The snow layer; with cover_thickness_voxels > 0 thinner snow reaches that far into the solid "
           "(for a mesh of the first frames; volumes want 0); half_width_voxels > 0 narrows its band "
           "below the sim's; phi_dynamic (a copy of an earlier frame's) gives that frame's layer, and "
           "may be asked for while the next frame simulates")
        .def("snow_volume", [](const Snow& s) { nb::gil_scoped_release r; return s.snow_volume(); },
             "Measured snow volume, m^3: what the grid holds, by the voxels' inside fractions");
    return cls;
}

} // namespace snowpipe::py
