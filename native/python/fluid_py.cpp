/// @file fluid_py.cpp
/// @brief Bindings of fluid.h (FluidSolver, FluidWind) and flake.h for snowpipe._native.
///
/// Arrays cross as C-contiguous CPU ndarrays; points are (N, 3) float32 metres in the sim frame.
/// Every call that steps, solves or classifies releases the GIL.
#include "fluid.h"
#include "flake.h"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <cmath>
#include <limits>
#include <vector>

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using snowpipe::FluidSolver;
using snowpipe::FluidWind;
using Vec3d = openvdb::Vec3d;

using Points = nb::ndarray<const float, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;
using Boxes = nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu>;
using Mask = nb::ndarray<const bool, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using Dense = nb::ndarray<const float, nb::ndim<3>, nb::c_contig, nb::device::cpu>;

template <class T>
nb::ndarray<nb::numpy, T> to_numpy(std::vector<T>&& data, std::initializer_list<size_t> shape)
{
    auto* owned = new std::vector<T>(std::move(data));
    nb::capsule owner(owned, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
    return nb::ndarray<nb::numpy, T>(owned->data(), shape, owner);
}

Vec3d vec(const std::array<double, 3>& a) { return Vec3d(a[0], a[1], a[2]); }

nb::dict stats_dict(const snowpipe::FluidStats& s)
{
    nb::dict d;
    d["steps"] = s.steps;
    d["steady_steps"] = s.steady_steps;
    d["steady_solves"] = s.steady_solves;
    d["steady_converged"] = s.steady_converged;
    d["steady_change"] = s.steady_change;
    d["resolves"] = s.resolves;
    d["averaged_steps"] = s.averaged_steps;
    d["pressure_iterations"] = s.pressure_iterations;
    d["pressure_residual"] = s.pressure_residual;
    d["pressure_converged"] = s.pressure_converged;
    d["pressure_iterations_total"] = s.pressure_iterations_total;
    d["max_divergence"] = s.max_divergence;
    d["last_dt"] = s.last_dt;
    d["fluid_cells"] = s.fluid_cells;
    d["solid_cells"] = s.solid_cells;
    d["reclassified_cells"] = s.reclassified_cells;
    d["projections_only"] = s.projections_only;
    return d;
}

// FluidWind::State as flat arrays for a checkpoint's npz: (counters, reals, solid, velocity,
// potential). The counter and real orders are fixed here and nowhere else.
using U64 = nb::ndarray<const uint64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using F64 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using U8 = nb::ndarray<const uint8_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

nb::tuple wind_state_arrays(const FluidWind& w)
{
    FluidWind::State st = w.state();
    const snowpipe::FluidStats& s = st.solver.stats;
    std::vector<uint64_t> counters{s.steps, s.steady_steps, s.steady_solves, uint64_t(s.steady_converged),
                                   s.resolves, s.averaged_steps, uint64_t(s.pressure_iterations),
                                   uint64_t(s.pressure_converged), s.pressure_iterations_total, s.fluid_cells,
                                   s.solid_cells, s.reclassified_cells, s.projections_only,
                                   st.changed_since_solve, uint64_t(st.initial_solve_pending)};
    std::vector<double> reals{s.steady_change, s.pressure_residual, s.max_divergence, s.last_dt};
    const size_t nc = counters.size(), nr = reals.size(), ns = st.solver.solid.size(),
                 nv = st.solver.velocity.size(), np = st.solver.potential.size();
    return nb::make_tuple(to_numpy(std::move(counters), {nc}), to_numpy(std::move(reals), {nr}),
                          to_numpy(std::move(st.solver.solid), {ns}), to_numpy(std::move(st.solver.velocity), {nv}),
                          to_numpy(std::move(st.solver.potential), {np}));
}

void set_wind_state_arrays(FluidWind& w, const U64& counters, const F64& reals, const U8& solid,
                           const F64& velocity, const F64& potential)
{
    if (counters.shape(0) != 15 || reals.shape(0) != 4)
        throw std::invalid_argument("FluidWind.set_state: expected 15 counters and 4 reals, got " +
                                    std::to_string(counters.shape(0)) + " and " + std::to_string(reals.shape(0)));
    const uint64_t* c = counters.data();
    const double* r = reals.data();
    FluidWind::State st;
    snowpipe::FluidStats& s = st.solver.stats;
    s.steps = c[0]; s.steady_steps = c[1]; s.steady_solves = c[2]; s.steady_converged = c[3] != 0;
    s.resolves = c[4]; s.averaged_steps = c[5]; s.pressure_iterations = int(c[6]);
    s.pressure_converged = c[7] != 0; s.pressure_iterations_total = c[8]; s.fluid_cells = c[9];
    s.solid_cells = c[10]; s.reclassified_cells = c[11]; s.projections_only = c[12];
    st.changed_since_solve = c[13];
    st.initial_solve_pending = c[14] != 0;
    s.steady_change = r[0]; s.pressure_residual = r[1]; s.max_divergence = r[2]; s.last_dt = r[3];
    st.solver.solid.assign(solid.data(), solid.data() + solid.shape(0));
    st.solver.velocity.assign(velocity.data(), velocity.data() + velocity.shape(0));
    st.solver.potential.assign(potential.data(), potential.data() + potential.shape(0));
    w.set_state(st);
}

snowpipe::FluidSettings make_settings(double viscosity, const std::string& advection, double vorticity_epsilon,
                                      double cfl, const std::string& preconditioner, double pressure_tolerance,
                                      int pressure_max_iterations, int grain_size)
{
    snowpipe::FluidSettings s;
    s.viscosity_m2ps = viscosity;
    s.advection = snowpipe::parse_advection(advection);
    s.vorticity_epsilon = vorticity_epsilon;
    s.cfl = cfl;
    s.preconditioner = snowpipe::parse_preconditioner(preconditioner);
    s.pressure_tolerance = pressure_tolerance;
    s.pressure_max_iterations = pressure_max_iterations;
    s.grain_size = grain_size;
    return s;
}

/// A dense phi array (voxel (i, j, k) centred at origin + voxel_size * (i, j, k)) as a level set grid.
openvdb::FloatGrid::Ptr dense_to_grid(const Dense& phi, const std::array<double, 3>& origin, double voxel_size)
{
    if (!(voxel_size > 0.0)) throw std::invalid_argument("phi_voxel_size must be positive");
    auto grid = openvdb::FloatGrid::create(float(3.0 * voxel_size));
    auto xform = openvdb::math::Transform::createLinearTransform(voxel_size);
    xform->postTranslate(vec(origin));
    grid->setTransform(xform);
    grid->setGridClass(openvdb::GRID_LEVEL_SET);
    auto acc = grid->getAccessor();
    const size_t nx = phi.shape(0), ny = phi.shape(1), nz = phi.shape(2);
    const float* p = phi.data();
    for (size_t i = 0; i < nx; ++i)
        for (size_t j = 0; j < ny; ++j)
            for (size_t k = 0; k < nz; ++k)
                acc.setValue(openvdb::Coord(int(i), int(j), int(k)), p[(i * ny + j) * nz + k]);
    return grid;
}

std::vector<uint8_t> boxes_mask(const FluidSolver& s, const Boxes& boxes)
{
    const auto n = s.dims();
    const Vec3d o = s.origin();
    const double h = s.cell_size();
    std::vector<uint8_t> mask(size_t(n[0]) * size_t(n[1]) * size_t(n[2]), 0);
    const double* b = boxes.data();
    for (int i = 0; i < n[0]; ++i)
        for (int j = 0; j < n[1]; ++j)
            for (int k = 0; k < n[2]; ++k) {
                const Vec3d p = o + Vec3d(i + 0.5, j + 0.5, k + 0.5) * h;
                for (size_t q = 0; q < boxes.shape(0); ++q) {
                    const double* r = b + 6 * q;
                    if (p[0] >= r[0] && p[1] >= r[1] && p[2] >= r[2] && p[0] <= r[3] && p[1] <= r[4] && p[2] <= r[5]) {
                        mask[(size_t(i) * size_t(n[1]) + size_t(j)) * size_t(n[2]) + size_t(k)] = 1;
                        break;
                    }
                }
            }
    return mask;
}

nb::ndarray<nb::numpy, float> velocity_grid(const FluidSolver& s)
{
    const auto n = s.dims();
    std::vector<float> out(size_t(n[0]) * size_t(n[1]) * size_t(n[2]) * 3);
    size_t o = 0;
    for (int i = 0; i < n[0]; ++i)
        for (int j = 0; j < n[1]; ++j)
            for (int k = 0; k < n[2]; ++k) {
                const Vec3d v = s.cell_velocity(i, j, k);
                out[o++] = float(v[0]);
                out[o++] = float(v[1]);
                out[o++] = float(v[2]);
            }
    return to_numpy(std::move(out), {size_t(n[0]), size_t(n[1]), size_t(n[2]), 3});
}

nb::ndarray<nb::numpy, bool> solid_grid(const FluidSolver& s)
{
    const auto n = s.dims();
    const std::vector<uint8_t>& m = s.solid_mask();
    auto* owned = new bool[m.size()];
    for (size_t c = 0; c < m.size(); ++c) owned[c] = m[c] != 0;
    nb::capsule owner(owned, [](void* p) noexcept { delete[] static_cast<bool*>(p); });
    return nb::ndarray<nb::numpy, bool>(owned, {size_t(n[0]), size_t(n[1]), size_t(n[2])}, owner);
}

template <class Sampler>
nb::ndarray<nb::numpy, float> sample_points(const Points& pts, const Sampler& f)
{
    const size_t n = pts.shape(0);
    std::vector<float> out(n * 3);
    const float* p = pts.data();
    {
        nb::gil_scoped_release release;
        for (size_t i = 0; i < n; ++i) {
            const Vec3d v = f(Vec3d(p[3 * i], p[3 * i + 1], p[3 * i + 2]));
            out[3 * i] = float(v[0]);
            out[3 * i + 1] = float(v[1]);
            out[3 * i + 2] = float(v[2]);
        }
    }
    return to_numpy(std::move(out), {n, 3});
}

/// A uniform field with a chosen max speed and cell size, for flake_max_dt from Python.
class BoundedWind final : public snowpipe::WindField {
public:
    BoundedWind(const Vec3d& v, double cell) : m_v(v), m_cell(cell) {}
    Vec3d velocity(const Vec3d&) const override { return m_v; }
    double max_speed() const override { return m_v.length(); }
    double cell_size() const override { return m_cell; }
private:
    Vec3d m_v;
    double m_cell;
};

} // namespace

void bind_fluid(nb::module_& m)
{
    nb::class_<FluidSolver>(m, "FluidSolver",
                            "Stam stable-fluids solver on a MAC grid (sim frame metres, m/s, seconds).")
        .def("__init__",
             [](FluidSolver* self, std::array<double, 3> origin, double cell_size, std::array<int, 3> dims,
                double viscosity, const std::string& advection, double vorticity_epsilon, double cfl,
                const std::string& preconditioner, double pressure_tolerance, int pressure_max_iterations,
                int grain_size) {
                 new (self) FluidSolver(vec(origin), cell_size, dims,
                                        make_settings(viscosity, advection, vorticity_epsilon, cfl, preconditioner,
                                                      pressure_tolerance, pressure_max_iterations, grain_size));
             },
             "origin"_a, "cell_size"_a, "dims"_a, "viscosity"_a = 1.5e-5, "advection"_a = "semi_lagrangian",
             "vorticity_epsilon"_a = 0.0, "cfl"_a = 1.0, "preconditioner"_a = "multigrid",
             "pressure_tolerance"_a = 1e-6, "pressure_max_iterations"_a = 1000, "grain_size"_a = 1)
        .def_prop_ro("dims", [](const FluidSolver& s) { return s.dims(); })
        .def_prop_ro("origin", [](const FluidSolver& s) {
            const Vec3d o = s.origin();
            return std::array<double, 3>{o[0], o[1], o[2]};
        })
        .def_prop_ro("domain_max", [](const FluidSolver& s) {
            const Vec3d o = s.domain_max();
            return std::array<double, 3>{o[0], o[1], o[2]};
        })
        .def_prop_ro("cell_size", &FluidSolver::cell_size)
        .def_prop_ro("max_speed", &FluidSolver::max_speed)
        .def("set_boundary",
             [](FluidSolver& s, const std::string& face, const std::string& kind, std::array<double, 3> v) {
                 s.set_boundary(snowpipe::parse_face(face),
                                snowpipe::BoundaryCondition{snowpipe::parse_boundary_kind(kind), vec(v)});
             },
             "face"_a, "kind"_a, "velocity"_a = std::array<double, 3>{0.0, 0.0, 0.0},
             "Set one face: 'velocity' (Dirichlet; zero = no-slip wall, tangential = moving lid, normal = inflow), "
             "'slip' or 'outflow'.")
        .def("set_solid_mask",
             [](FluidSolver& s, const Mask& mask) {
                 const auto n = s.dims();
                 if (mask.shape(0) != size_t(n[0]) || mask.shape(1) != size_t(n[1]) || mask.shape(2) != size_t(n[2]))
                     throw std::invalid_argument("set_solid_mask: mask shape does not match dims");
                 std::vector<uint8_t> m(mask.size());
                 for (size_t c = 0; c < m.size(); ++c) m[c] = mask.data()[c] ? 1 : 0;
                 nb::gil_scoped_release release;
                 return s.set_solid_mask(m);
             },
             "mask"_a, "Replace the solid cells with a bool (nx, ny, nz) mask; returns the number of changed cells.")
        .def("set_solid_boxes",
             [](FluidSolver& s, const Boxes& boxes) {
                 std::vector<uint8_t> m = boxes_mask(s, boxes);
                 nb::gil_scoped_release release;
                 return s.set_solid_mask(m);
             },
             "boxes"_a, "Solid where a cell centre is inside any (xmin, ymin, zmin, xmax, ymax, zmax) box, metres.")
        .def("classify_solids",
             [](FluidSolver& s, const Dense& phi, std::array<double, 3> origin, double voxel_size) {
                 auto grid = dense_to_grid(phi, origin, voxel_size);
                 nb::gil_scoped_release release;
                 return s.classify_solids(*grid);
             },
             "phi"_a, "phi_origin"_a, "phi_voxel_size"_a)
        .def("solid_mask", &solid_grid)
        .def("fill_velocity", [](FluidSolver& s, std::array<double, 3> v) { s.fill_velocity(vec(v)); }, "velocity"_a)
        .def("max_stable_dt", &FluidSolver::max_stable_dt)
        .def("step", &FluidSolver::step, "dt"_a = 0.0, nb::call_guard<nb::gil_scoped_release>())
        .def("solve_steady", &FluidSolver::solve_steady, "tolerance"_a = 1e-4, "max_steps"_a = 10000,
             nb::call_guard<nb::gil_scoped_release>())
        .def("project", &FluidSolver::project, nb::call_guard<nb::gil_scoped_release>())
        .def("average", &FluidSolver::average, "steps"_a, nb::call_guard<nb::gil_scoped_release>(),
             "Step `steps` times and keep the time-mean field; returns the steps averaged.")
        .def("velocity_grid", &velocity_grid, "Cell-centred velocity, (nx, ny, nz, 3) float32, m/s.")
        .def("sample", [](const FluidSolver& s, const Points& pts) {
                 return sample_points(pts, [&](const Vec3d& p) { return s.velocity(p); });
             }, "points"_a, "Trilinear velocity at (N, 3) float32 points (metres), clamped to the domain.")
        .def("potential", &FluidSolver::potential, "i"_a, "j"_a, "k"_a)
        .def("stats", [](const FluidSolver& s) { return stats_dict(s.stats()); });

    // FluidWind is a WindField, so SnowSimulation (simulation_py.cpp, bound first by module.cpp)
    // takes it as its wind. A standalone build without those bindings registers a minimal base.
    if (!nb::type<snowpipe::WindField>().is_valid()) {
        nb::class_<snowpipe::WindField>(m, "WindField", "Air velocity field in the sim frame (m/s)")
            .def("velocity", [](const snowpipe::WindField& w, double x, double y, double z) {
                const Vec3d v = w.velocity(Vec3d(x, y, z));
                return std::array<double, 3>{v[0], v[1], v[2]};
            }, "x"_a, "y"_a, "z"_a)
            .def_prop_ro("max_speed", &snowpipe::WindField::max_speed);
    }
    nb::class_<FluidWind, snowpipe::WindField>(m, "FluidWind",
                                               "wind.mode = 'fluid': the steady wind of a FluidSolver over the scene.")
        .def("__init__",
             [](FluidWind* self, std::array<double, 3> domain_min, std::array<double, 3> domain_max,
                std::array<double, 3> wind, int resolution, double viscosity, const std::string& advection,
                double vorticity_epsilon, double cfl, const std::string& preconditioner, double pressure_tolerance,
                int pressure_max_iterations, int grain_size, double steady_tolerance, uint64_t max_steady_steps,
                uint64_t resolve_max_steps, uint64_t average_steps, uint64_t resolve_average_steps,
                bool ground_slip, std::optional<Dense> phi,
                std::array<double, 3> phi_origin, double phi_voxel_size, uint64_t resolve_min_changed_cells,
                double classify_hysteresis_voxels, double profile_roughness_m, double profile_reference_height_m) {
                 snowpipe::FluidWindParams p;
                 p.domain_min_m = vec(domain_min);
                 p.domain_max_m = vec(domain_max);
                 p.wind_mps = vec(wind);
                 p.resolution = resolution;
                 p.settings = make_settings(viscosity, advection, vorticity_epsilon, cfl, preconditioner,
                                            pressure_tolerance, pressure_max_iterations, grain_size);
                 p.steady_tolerance = steady_tolerance;
                 p.max_steady_steps = max_steady_steps;
                 p.resolve_max_steps = resolve_max_steps;
                 p.average_steps = average_steps;
                 p.resolve_average_steps = resolve_average_steps;
                 p.ground_slip = ground_slip;
                 p.resolve_min_changed_cells = resolve_min_changed_cells;
                 p.classify_hysteresis_voxels = classify_hysteresis_voxels;
                 p.profile_roughness_m = profile_roughness_m;
                 p.profile_reference_height_m = profile_reference_height_m;
                 openvdb::FloatGrid::Ptr grid;
                 if (phi) grid = dense_to_grid(*phi, phi_origin, phi_voxel_size);
                 nb::gil_scoped_release release;
                 new (self) FluidWind(p, grid.get());
             },
             "domain_min"_a, "domain_max"_a, "wind"_a, "resolution"_a = 64, "viscosity"_a = 1.5e-5,
             "advection"_a = "semi_lagrangian", "vorticity_epsilon"_a = 0.0, "cfl"_a = 1.0,
             "preconditioner"_a = "multigrid", "pressure_tolerance"_a = 1e-6, "pressure_max_iterations"_a = 1000,
             "grain_size"_a = 1, "steady_tolerance"_a = 1e-3, "max_steady_steps"_a = 1000,
             "resolve_max_steps"_a = 150, "average_steps"_a = 200, "resolve_average_steps"_a = 50,
             "ground_slip"_a = false, "phi"_a = nb::none(),
             "phi_origin"_a = std::array<double, 3>{0.0, 0.0, 0.0}, "phi_voxel_size"_a = 1.0,
             "resolve_min_changed_cells"_a = 1, "classify_hysteresis_voxels"_a = 0.0,
             "profile_roughness_m"_a = 0.0, "profile_reference_height_m"_a = 10.0)
        .def("update_solids",
             [](FluidWind& w, const Dense& phi, std::array<double, 3> origin, double voxel_size) {
                 auto grid = dense_to_grid(phi, origin, voxel_size);
                 nb::gil_scoped_release release;
                 return w.update_solids(*grid);
             },
             "phi"_a, "phi_origin"_a, "phi_voxel_size"_a,
             "Re-classify against a dense phi (voxel (i,j,k) at phi_origin + phi_voxel_size * (i,j,k)); "
             "re-solves when any cell changed; returns the number of changed cells.")
        .def("sample", [](const FluidWind& w, const Points& pts) {
                 return sample_points(pts, [&](const Vec3d& p) { return w.velocity(p); });
             }, "points"_a, "WindField::velocity at (N, 3) float32 points; the global wind outside the domain.")
        .def("velocity_grid", [](const FluidWind& w) { return velocity_grid(w.solver()); })
        .def("solid_mask", [](const FluidWind& w) { return solid_grid(w.solver()); })
        .def("stats", [](const FluidWind& w) { return stats_dict(w.stats()); })
        .def("state", &wind_state_arrays,
             "(counters u64, reals f64, solid u8, velocity f64, potential f64): all a checkpoint needs "
             "for the wind to go on as it would have")
        .def("set_state", &set_wind_state_arrays, "counters"_a, "reals"_a, "solid"_a, "velocity"_a,
             "potential"_a, "Put back a state() of a FluidWind built with the same parameters")
        .def_prop_ro("max_speed", &FluidWind::max_speed)
        .def_prop_ro("cell_size", &FluidWind::cell_size)
        .def_prop_ro("initial_solve_pending", &FluidWind::initial_solve_pending)
        .def_prop_ro("dims", [](const FluidWind& w) { return w.solver().dims(); })
        .def_prop_ro("origin", [](const FluidWind& w) {
            const Vec3d o = w.solver().origin();
            return std::array<double, 3>{o[0], o[1], o[2]};
        })
        .def_prop_ro("domain_max", [](const FluidWind& w) {
            const Vec3d o = w.solver().domain_max();
            return std::array<double, 3>{o[0], o[1], o[2]};
        });

    m.def("flake_trajectory",
          [](double fall_speed, std::array<double, 3> wind, double dt, uint64_t steps, uint64_t seed, double flutter,
             double gravity) {
              snowpipe::FlakeParams p;
              p.fall_speed_mps = fall_speed;
              p.gravity_mps2 = gravity;
              p.flutter_amplitude_m = flutter;
              snowpipe::ConstantWind air(vec(wind));
              snowpipe::FlakeState st;
              snowpipe::flake_seed(st, seed, p);
              std::vector<double> out((steps + 1) * 6);
              {
                  nb::gil_scoped_release release;
                  for (uint64_t s = 0; s <= steps; ++s) {
                      double* o = out.data() + 6 * s;
                      for (int d = 0; d < 3; ++d) { o[d] = st.position[d]; o[3 + d] = st.velocity[d]; }
                      if (s < steps) snowpipe::flake_step(st, air, p, dt);
                  }
              }
              return to_numpy(std::move(out), {size_t(steps + 1), 2, 3});
          },
          "fall_speed"_a, "wind_velocity"_a, "dt"_a, "steps"_a, "seed"_a = 0, "flutter"_a = 0.0,
          "gravity"_a = 9.81,
          "Euler-step one flake from rest at the origin in a uniform wind; returns (steps+1, 2, 3) float64 "
          "[position (m), velocity (m/s)] per step.");

    m.def("flake_max_dt",
          [](double fall_speed, std::array<double, 3> wind, double cell_size, double max_distance, double flutter,
             double cfl) {
              snowpipe::FlakeParams p;
              p.fall_speed_mps = fall_speed;
              p.flutter_amplitude_m = flutter;
              p.cfl = cfl;
              return snowpipe::flake_max_dt(p, BoundedWind(vec(wind), cell_size), max_distance);
          },
          "fall_speed"_a, "wind_velocity"_a, "cell_size"_a = std::numeric_limits<double>::infinity(),
          "max_distance"_a = std::numeric_limits<double>::infinity(), "flutter"_a = 0.0, "cfl"_a = 1.0,
          "flake_max_dt for a uniform wind with the given cell size, seconds.");
}
