/// @file fluid_wind.cpp
/// @brief FluidWind, the "fluid" wind mode on top of FluidSolver, and the fluid enum parsers.
#include "fluid.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace snowpipe {

// ------------------------------------------------------------------------------------------
// FluidWind

namespace {

using Vec3d = openvdb::Vec3d;

std::array<int, 3> wind_dims(const FluidWindParams& p, double& h)
{
    const Vec3d ext = p.domain_max_m - p.domain_min_m;
    if (!(ext[0] > 0.0 && ext[1] > 0.0 && ext[2] > 0.0))
        throw std::invalid_argument("FluidWind: domain_max must exceed domain_min on every axis");
    if (p.resolution < 2)
        throw std::invalid_argument("FluidWind: resolution must be >= 2, got " + std::to_string(p.resolution));
    h = std::max(ext[0], ext[1]) / double(p.resolution);
    std::array<int, 3> n;
    for (int d = 0; d < 3; ++d) n[size_t(d)] = std::max(1, int(std::ceil(ext[d] / h - 1e-9)));
    return n;
}

FluidSolver make_wind_solver(const FluidWindParams& p)
{
    double h = 1.0;
    const std::array<int, 3> n = wind_dims(p, h);
    FluidSolver s(p.domain_min_m, h, n, p.settings);
    const Vec3d& w = p.wind_mps;
    const double tiny = 1e-9 * std::max(1.0, w.length());
    for (int d = 0; d < 3; ++d) {
        BoundaryCondition wind{BoundaryKind::velocity, w, p.profile_roughness_m, p.profile_reference_height_m};
        BoundaryCondition open{BoundaryKind::outflow, Vec3d(0.0)};
        const bool leaves_max = w[d] > tiny, leaves_min = w[d] < -tiny;
        s.set_boundary(Face(2 * d), leaves_min ? open : wind);
        s.set_boundary(Face(2 * d + 1), leaves_max ? open : wind);
    }
    // The ground: a wall, no-slip unless asked otherwise.
    s.set_boundary(Face::z_min, BoundaryCondition{p.ground_slip ? BoundaryKind::slip : BoundaryKind::velocity, Vec3d(0.0)});
    return s;
}

} // namespace

FluidWind::FluidWind(const FluidWindParams& params, const openvdb::FloatGrid* phi_dynamic)
    : m_params(params), m_solver(make_wind_solver(params))
{
    if (phi_dynamic) m_solver.classify_solids(*phi_dynamic, 0.0, /*ground_continues=*/true);
    m_solver.fill_velocity(params.wind_mps);
    m_solver.project();
    if (phi_dynamic) {
        solve(params.max_steady_steps, params.average_steps);
    } else {
        m_initial_solve_pending = true;  // the first update_solids() brings the scene and solves
    }
}

void FluidWind::solve(uint64_t max_steps, uint64_t average_steps)
{
    m_solver.stats().averaged_steps = 0;
    if (m_solver.solve_steady(m_params.steady_tolerance, max_steps)) return;
    // No steady state (an unsteady wake): use the mean flow over a window instead of a snapshot.
    m_solver.average(average_steps);
}

bool FluidWind::contains(const openvdb::Vec3d& p) const
{
    const Vec3d a = m_solver.origin(), b = m_solver.domain_max();
    return p[0] >= a[0] && p[1] >= a[1] && p[2] >= a[2] && p[0] <= b[0] && p[1] <= b[1] && p[2] <= b[2];
}

openvdb::Vec3d FluidWind::velocity(const openvdb::Vec3d& position_m) const
{
    if (!contains(position_m)) return m_params.wind_mps;
    return m_solver.velocity(position_m);
}

double FluidWind::max_speed() const { return std::max(m_solver.max_speed(), m_params.wind_mps.length()); }

double FluidWind::cell_size() const { return m_solver.cell_size(); }

size_t FluidWind::update_solids(const openvdb::FloatGrid& phi_dynamic)
{
    // The scene's ground stands for ground that goes on: the domain's margin continues it, so
    // the wind meets no step at its edge. Over a 4 m ground sheet at 8 m/s the one-cell step
    // lifted the air at 0.7 m/s over the upwind edge, and the upwind metre stayed bare.
    const size_t changed = m_solver.classify_solids(
        phi_dynamic, m_params.classify_hysteresis_voxels * phi_dynamic.voxelSize()[0], true);
    m_solver.stats().reclassified_cells += changed;
    m_changed_since_solve += changed;
    if (!m_initial_solve_pending && !changed) return changed;
    // Changed cells' faces are walls now: keep the flow divergence-free around them, and start
    // any solve from a divergence-free field.
    m_solver.project();
    if (m_initial_solve_pending) {
        m_initial_solve_pending = false;
        m_changed_since_solve = 0;
        solve(m_params.max_steady_steps, m_params.average_steps);
    } else if (m_changed_since_solve >= std::max<uint64_t>(1, m_params.resolve_min_changed_cells)) {
        m_changed_since_solve = 0;
        m_solver.stats().resolves += 1;
        solve(m_params.resolve_max_steps, m_params.resolve_average_steps);
    } else {
        m_solver.stats().projections_only += 1;  // a few cells: not worth a re-solve
    }
    return changed;
}

// ------------------------------------------------------------------------------------------
// Parsers

Face parse_face(const std::string& s)
{
    static const char* names[6] = {"x_min", "x_max", "y_min", "y_max", "z_min", "z_max"};
    for (int f = 0; f < 6; ++f)
        if (s == names[f]) return Face(f);
    throw std::invalid_argument("unknown face '" + s + "' [hint: x_min, x_max, y_min, y_max, z_min, z_max]");
}

BoundaryKind parse_boundary_kind(const std::string& s)
{
    if (s == "velocity" || s == "wall" || s == "inflow") return BoundaryKind::velocity;
    if (s == "slip") return BoundaryKind::slip;
    if (s == "outflow") return BoundaryKind::outflow;
    throw std::invalid_argument("unknown boundary kind '" + s + "' [hint: velocity, wall, inflow, slip, outflow]");
}

AdvectionScheme parse_advection(const std::string& s)
{
    if (s == "semi_lagrangian") return AdvectionScheme::semi_lagrangian;
    if (s == "maccormack") return AdvectionScheme::maccormack;
    if (s == "bfecc") return AdvectionScheme::bfecc;
    throw std::invalid_argument("unknown advection scheme '" + s + "' [hint: semi_lagrangian, maccormack, bfecc]");
}

Preconditioner parse_preconditioner(const std::string& s)
{
    if (s == "multigrid") return Preconditioner::multigrid;
    if (s == "mic0") return Preconditioner::mic0;
    if (s == "jacobi") return Preconditioner::jacobi;
    throw std::invalid_argument("unknown preconditioner '" + s + "' [hint: multigrid, mic0, jacobi]");
}

} // namespace snowpipe
