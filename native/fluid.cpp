/// @file fluid.cpp
/// @brief Stam stable fluids on a MAC grid with an MGPCG / MIC(0)-PCG pressure projection.
///
/// Kept light on purpose: a plain dense grid in std::vector, TBB parallel_for, and only
/// openvdb.h plus Interpolation.h (BoxSampler) from OpenVDB.
///
/// This file holds FluidSolver::Impl's classification, projection (PCG) and driver, and
/// FluidSolver's methods; the advection step is in fluid_advection.cpp, the pressure
/// preconditioners in fluid_pressure.cpp, FluidWind and the parsers in fluid_wind.cpp.
#include "fluid.h"

#include "detail/fluid_impl.h"

#include <openvdb/tools/Interpolation.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace snowpipe {

/// @cond SNOWPIPE_INTERNAL
namespace {

using Vec3d = openvdb::Vec3d;
using detail::FaceField;
using detail::PLevel;
using detail::build_pressure_system;
using detail::level_apply;
using detail::parallel_chunks;
using detail::parallel_max;
using detail::parallel_range;
using detail::parallel_sum;
using detail::precondition;

} // namespace
/// @endcond

// ------------------------------------------------------------------------------------------
// FluidSolver::Impl

void FluidSolver::Impl::init()
{
    solid.assign(cell_count(), 0);
    for (int c = 0; c < 3; ++c) {
        const int a = n[0] + (c == 0), b = n[1] + (c == 1), d = n[2] + (c == 2);
        for (auto* f : {&vel[c], &adv[c], &scratch[c]}) f->resize(a, b, d);
        if (set.advection != AdvectionScheme::semi_lagrangian) {  // stencil bounds for the clamp
            lo[c].resize(a, b, d);
            hi[c].resize(a, b, d);
        }
        fixed[c].assign(vel[c].v.size(), 1);
    }
    dirty = true;
}

// ---- classification -------------------------------------------------------------------

void FluidSolver::Impl::rebuild()
{
    // Face flags.
    for (int c = 0; c < 3; ++c) {
        FaceField& f = vel[c];
        std::vector<uint8_t>& fx = fixed[c];
        std::fill(fx.begin(), fx.end(), 1);
        for (int i = 0; i < f.m[0]; ++i)
            for (int j = 0; j < f.m[1]; ++j)
                for (int k = 0; k < f.m[2]; ++k) {
                    int ijk[3] = {i, j, k};
                    const int ic = ijk[c];
                    const bool has_lo = ic > 0, has_hi = ic < n[c];
                    int lo_ijk[3] = {i, j, k};
                    lo_ijk[c] -= 1;
                    const bool lo_fluid = has_lo && !solid[cell(lo_ijk[0], lo_ijk[1], lo_ijk[2])];
                    const bool hi_fluid = has_hi && !solid[cell(i, j, k)];
                    uint8_t flag = 1;
                    if (has_lo && has_hi) {
                        flag = (lo_fluid && hi_fluid) ? 0 : (lo_fluid || hi_fluid) ? 1 : 3;
                    } else {
                        const bool inside_fluid = has_lo ? lo_fluid : hi_fluid;
                        const BoundaryCondition& b = bc[size_t(2 * c + (has_lo ? 1 : 0))];
                        if (!inside_fluid) flag = 1;
                        else if (b.kind == BoundaryKind::outflow) flag = 0;
                        else if (b.kind == BoundaryKind::velocity) flag = 2;
                        else flag = 1;
                    }
                    fx[f.idx(i, j, k)] = flag;
                }
    }
    // Pressure levels.
    std::array<bool, 6> outflow{};
    for (int f = 0; f < 6; ++f) outflow[size_t(f)] = bc[size_t(f)].kind == BoundaryKind::outflow;
    const size_t N = cell_count();
    std::vector<uint8_t> fluid(N);
    uint64_t nfluid = 0;
    for (size_t c = 0; c < N; ++c) { fluid[c] = solid[c] ? 0 : 1; nfluid += fluid[c]; }
    stats.fluid_cells = nfluid;
    stats.solid_cells = N - nfluid;

    build_pressure_system(ps, n, fluid, outflow, set.preconditioner);
    dirty = false;
    enforce_fixed(vel);
    refresh();
}

// ---- boundary handling ----------------------------------------------------------------

double FluidSolver::Impl::fixed_value(int c, const int ijk[3], uint8_t flag) const
{
    if (flag != 2) return 0.0;
    const int face = 2 * c + (ijk[c] == 0 ? 0 : 1);
    // Faces of component c sit at z = k h (c = z) or (k + 1/2) h above the floor.
    return bc[size_t(face)].velocity_mps[c] * bc[size_t(face)].profile((ijk[2] + (c == 2 ? 0.0 : 0.5)) * h);
}

namespace {

/// Calls fn(id, ijk) for every face of @a f, its x rows in parallel.
template <class Fn>
void for_each_face(const detail::FaceField& f, int grain, const Fn& fn)
{
    parallel_range(f.m[0], grain, [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < f.m[1]; ++j)
                for (int k = 0; k < f.m[2]; ++k) {
                    const int ijk[3] = {i, j, k};
                    fn(f.idx(i, j, k), ijk);
                }
    });
}

} // namespace

void FluidSolver::Impl::enforce_fixed(std::array<FaceField, 3>& F) const
{
    for (int c = 0; c < 3; ++c) {
        FaceField& f = F[c];
        const std::vector<uint8_t>& fx = fixed[c];
        for_each_face(f, grain(), [&](size_t id, const int* ijk) {
            if (fx[id]) f.v[id] = fixed_value(c, ijk, fx[id]);
        });
    }
}

// ---- sampling ---------------------------------------------------------------------------

void FluidSolver::Impl::extrapolate_into_solids(std::array<FaceField, 3>& F) const
{
    for (int c = 0; c < 3; ++c) {
        FaceField& f = F[c];
        const std::vector<uint8_t>& fx = fixed[c];
        // Reads free faces only and writes solid ones only, so the rows run in parallel.
        for_each_face(f, grain(), [&](size_t id, const int* at) {
            if (fx[id] != 3) return;
            double sum = 0.0;
            int count = 0;
            for (int d = 0; d < 3; ++d)
                for (int step = -1; step <= 1; step += 2) {
                    int nb[3] = {at[0], at[1], at[2]};
                    nb[d] += step;
                    if (nb[d] < 0 || nb[d] >= f.m[d]) continue;
                    const size_t nid = f.idx(nb[0], nb[1], nb[2]);
                    if (fx[nid] == 0) { sum += f.v[nid]; ++count; }
                }
            f.v[id] = count ? sum / count : 0.0;
        });
    }
}

void FluidSolver::Impl::refresh()
{
    extrapolate_into_solids(vel);
    fill_all_ghosts(vel);
    update_max_speed();
}

void FluidSolver::Impl::update_max_speed()
{
    double s2 = 0.0;
    for (int c = 0; c < 3; ++c) {
        const FaceField& f = vel[c];
        double m = parallel_max(f.v.size(), grain(), [&](size_t b, size_t e) {
            double mm = 0.0;
            for (size_t i = b; i < e; ++i) mm = std::max(mm, std::abs(f.v[i]));
            return mm;
        });
        // The ghost layer holds 2 ub - u; sampling inside the domain never exceeds max(|ub|, |u|).
        double mb = 0.0;
        for (const auto& b : bc) mb = std::max(mb, std::abs(b.velocity_mps[c]) * b.profile(n[2] * h));
        m = std::max(m, mb);
        s2 += m * m;
    }
    max_speed = std::sqrt(s2);
}

// ---- projection -------------------------------------------------------------------------

double FluidSolver::Impl::dot(const std::vector<double>& a, const std::vector<double>& b) const
{
    return parallel_sum(a.size(), grain(), [&](size_t s, size_t e) {
        double t = 0.0;
        for (size_t i = s; i < e; ++i) t += a[i] * b[i];
        return t;
    });
}

void FluidSolver::Impl::project_field(std::array<FaceField, 3>& F)
{
    ensure_built();
    const size_t N = cell_count();
    const PLevel& L = ps.levels[0];
    std::vector<double>& b = ps.rhs;
    // b = -h * sum of outgoing face velocities = -h^2 div u.
    parallel_range(n[0], grain(), [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < n[1]; ++j)
                for (int k = 0; k < n[2]; ++k) {
                    const size_t c = cell(i, j, k);
                    if (!L.fluid[c]) { b[c] = 0.0; continue; }
                    const double out = F[0].at(i + 1, j, k) - F[0].at(i, j, k) + F[1].at(i, j + 1, k) -
                                       F[1].at(i, j, k) + F[2].at(i, j, k + 1) - F[2].at(i, j, k);
                    b[c] = -h * out;
                }
    });
    if (ps.any_singular) {
        std::fill(ps.comp_sum.begin(), ps.comp_sum.end(), 0.0);
        std::fill(ps.comp_count.begin(), ps.comp_count.end(), 0.0);
        for (size_t c = 0; c < N; ++c) {
            const int id = ps.comp[c];
            if (id >= 0 && ps.comp_singular[size_t(id)]) { ps.comp_sum[size_t(id)] += b[c]; ps.comp_count[size_t(id)] += 1.0; }
        }
        for (size_t c = 0; c < N; ++c) {
            const int id = ps.comp[c];
            if (id >= 0 && ps.comp_singular[size_t(id)]) b[c] -= ps.comp_sum[size_t(id)] / ps.comp_count[size_t(id)];
        }
    }
    solve_pressure();
    // u -= grad phi on free faces (phi = 0 outside an outflow face).
    const std::vector<double>& phi = ps.phi;
    for (int c = 0; c < 3; ++c) {
        FaceField& f = F[c];
        for_free_face_indices(c, [&](size_t id, const int* at) {
            int ijk[3] = {at[0], at[1], at[2]};
            const double pr = ijk[c] < n[c] ? phi[cell(ijk[0], ijk[1], ijk[2])] : 0.0;
            ijk[c] -= 1;
            const double pl = ijk[c] >= 0 ? phi[cell(ijk[0], ijk[1], ijk[2])] : 0.0;
            f.v[id] -= (pr - pl) / h;
        });
    }
    stats.max_divergence = parallel_max(size_t(n[0]), grain(), [&](size_t i0, size_t i1) {
        double m = 0.0;
        for (size_t ii = i0; ii < i1; ++ii) {
            const int i = int(ii);
            for (int j = 0; j < n[1]; ++j)
                for (int k = 0; k < n[2]; ++k) {
                    if (!L.fluid[cell(i, j, k)]) continue;
                    const double out = F[0].at(i + 1, j, k) - F[0].at(i, j, k) + F[1].at(i, j + 1, k) -
                                       F[1].at(i, j, k) + F[2].at(i, j, k + 1) - F[2].at(i, j, k);
                    m = std::max(m, std::abs(out) / h);
                }
        }
        return m;
    });
}

void FluidSolver::Impl::solve_pressure()
{
    const PLevel& L = ps.levels[0];
    std::vector<double>& x = ps.phi;
    std::vector<double>& r = ps.r;
    std::vector<double>& z = ps.z;
    std::vector<double>& p = ps.p;
    std::vector<double>& q = ps.q;
    const std::vector<double>& b = ps.rhs;
    const size_t N = L.count;
    const double bnorm = std::sqrt(dot(b, b));
    stats.pressure_iterations = 0;
    stats.pressure_converged = true;
    if (bnorm == 0.0 || stats.fluid_cells == 0) {
        std::fill(x.begin(), x.end(), 0.0);
        stats.pressure_residual = 0.0;
        return;
    }
    level_apply(L, x, q, grain());
    for (size_t c = 0; c < N; ++c) r[c] = L.fluid[c] ? b[c] - q[c] : 0.0;
    double rnorm = std::sqrt(dot(r, r));
    const double tol = set.pressure_tolerance;
    // Absolute floor: a residual at round-off level of h * |u| per cell is converged even when
    // b itself is round-off (an already divergence-free field).
    const double floor = 1e-13 * h * std::max(max_speed, 1e-300) * std::sqrt(double(stats.fluid_cells));
    const double target = std::max(tol * bnorm, floor);
    if (rnorm <= target) {
        stats.pressure_residual = rnorm / bnorm;
        return;
    }
    precondition(ps, set.preconditioner, r, z, grain());
    p = z;
    double rz = dot(r, z);
    int it = 0;
    const int max_it = std::max(1, set.pressure_max_iterations);
    while (it < max_it) {
        level_apply(L, p, q, grain());
        const double pq = dot(p, q);
        if (!(pq > 0.0)) break;
        const double alpha = rz / pq;
        parallel_chunks(N, grain(), [&](size_t c0, size_t c1) {
            for (size_t c = c0; c < c1; ++c) {
                x[c] += alpha * p[c];
                r[c] -= alpha * q[c];
            }
        });
        ++it;
        rnorm = std::sqrt(dot(r, r));
        if (rnorm <= target) break;
        precondition(ps, set.preconditioner, r, z, grain());
        const double rz_new = dot(r, z);
        const double beta = rz_new / rz;
        rz = rz_new;
        parallel_chunks(N, grain(), [&](size_t c0, size_t c1) {
            for (size_t c = c0; c < c1; ++c) p[c] = z[c] + beta * p[c];
        });
    }
    stats.pressure_iterations = it;
    stats.pressure_iterations_total += uint64_t(it);
    stats.pressure_residual = rnorm / bnorm;
    stats.pressure_converged = rnorm <= target;
}

// ---- driver -----------------------------------------------------------------------------

double FluidSolver::Impl::stable_dt() const
{
    const double speed = std::max(max_speed, 1e-12);
    double dt = set.cfl * h / speed;
    const double nu = set.viscosity_m2ps;
    if (nu > 0.0) {
        int D = 0;
        for (int d = 0; d < 3; ++d) D += n[d] > 1 ? 1 : 0;
        D = std::max(D, 1);
        dt = std::min(dt, 0.9 * h * h / (2.0 * D * nu));
    }
    return dt;
}

double FluidSolver::Impl::step(double dt)
{
    ensure_built();
    if (!(dt > 0.0)) dt = stable_dt();
    if (!std::isfinite(dt)) dt = h;  // nothing moves and no viscosity: any step is exact
    advect(dt);
    diffuse(dt);
    confine_vorticity(dt);
    enforce_fixed(adv);
    project_field(adv);
    for (int c = 0; c < 3; ++c) std::swap(vel[c].v, adv[c].v);  // adv now holds u(n)
    refresh();
    stats.steps += 1;
    stats.last_dt = dt;
    return dt;
}

double FluidSolver::Impl::relative_change() const
{
    double d2 = 0.0, u2 = 0.0;
    for (int c = 0; c < 3; ++c) {
        const std::vector<double>& a = vel[c].v;
        const std::vector<double>& b = adv[c].v;
        const std::vector<uint8_t>& fx = fixed[c];
        d2 += parallel_sum(a.size(), grain(), [&](size_t s, size_t e) {
            double t = 0.0;
            for (size_t i = s; i < e; ++i) if (!fx[i]) t += (a[i] - b[i]) * (a[i] - b[i]);
            return t;
        });
        u2 += parallel_sum(a.size(), grain(), [&](size_t s, size_t e) {
            double t = 0.0;
            for (size_t i = s; i < e; ++i) if (!fx[i]) t += a[i] * a[i];
            return t;
        });
    }
    if (u2 <= 0.0) return d2 > 0.0 ? std::numeric_limits<double>::infinity() : 0.0;
    return std::sqrt(d2 / u2);
}

bool FluidSolver::Impl::solve_steady(double tolerance, uint64_t max_steps)
{
    ensure_built();
    stats.steady_solves += 1;
    stats.steady_steps = 0;
    stats.steady_converged = false;
    double U = 0.0;
    for (const auto& b : bc)
        if (b.kind == BoundaryKind::velocity) U = std::max(U, b.velocity_mps.length() * b.profile(n[2] * h));
    if (U <= 0.0) U = max_speed;
    const double Lext = h * double(*std::max_element(n.begin(), n.end()));
    if (U <= 0.0) {
        stats.steady_change = 0.0;
        stats.steady_converged = true;
        return true;
    }
    const double t_ref = Lext / U;
    int below = 0;
    constexpr int kPatience = 3;
    for (uint64_t s = 0; s < max_steps; ++s) {
        if (interrupter && interrupter()) break;
        const double dt = step(0.0);
        stats.steady_steps += 1;
        const double rate = relative_change() * t_ref / dt;
        stats.steady_change = rate;
        below = rate < tolerance ? below + 1 : 0;
        if (below >= kPatience) {
            stats.steady_converged = true;
            break;
        }
    }
    return stats.steady_converged;
}

uint64_t FluidSolver::Impl::average(uint64_t steps)
{
    ensure_built();
    std::array<std::vector<double>, 3> sum;
    for (int c = 0; c < 3; ++c) sum[c].assign(vel[c].v.size(), 0.0);
    uint64_t taken = 0;
    for (; taken < steps; ++taken) {
        if (interrupter && interrupter()) break;
        step(0.0);
        for (int c = 0; c < 3; ++c) {
            std::vector<double>& a = sum[c];
            const std::vector<double>& v = vel[c].v;
            parallel_chunks(a.size(), grain(), [&](size_t i0, size_t i1) {
                for (size_t i = i0; i < i1; ++i) a[i] += v[i];
            });
        }
    }
    if (taken > 0) {
        const double inv = 1.0 / double(taken);
        for (int c = 0; c < 3; ++c)
            for (size_t i = 0; i < sum[c].size(); ++i) vel[c].v[i] = sum[c][i] * inv;
        enforce_fixed(vel);
        refresh();
    }
    stats.averaged_steps = taken;
    return taken;
}

size_t FluidSolver::Impl::set_mask(const std::vector<uint8_t>& mask)
{
    if (mask.size() != cell_count())
        throw std::invalid_argument("FluidSolver::set_solid_mask: mask has " + std::to_string(mask.size()) +
                                    " cells, the grid has " + std::to_string(cell_count()) +
                                    " [hint: shape (nx, ny, nz), C order]");
    size_t changed = 0;
    for (size_t c = 0; c < mask.size(); ++c) {
        const uint8_t s = mask[c] ? 1 : 0;
        if (s != solid[c]) { ++changed; solid[c] = s; }
    }
    if (changed || dirty) {
        dirty = true;
        rebuild();
    }
    return changed;
}

// ------------------------------------------------------------------------------------------
// FluidSolver

FluidSolver::FluidSolver(const openvdb::Vec3d& origin_m, double cell_size_m, const std::array<int, 3>& dims,
                         const FluidSettings& settings)
    : m_impl(std::make_unique<Impl>())
{
    if (!(cell_size_m > 0.0) || !std::isfinite(cell_size_m))
        throw std::invalid_argument("FluidSolver: cell_size must be positive, got " + std::to_string(cell_size_m));
    for (int d = 0; d < 3; ++d)
        if (dims[size_t(d)] < 1)
            throw std::invalid_argument("FluidSolver: dims must be >= 1, got " + std::to_string(dims[size_t(d)]));
    if (!(settings.cfl > 0.0))
        throw std::invalid_argument("FluidSolver: cfl must be positive");
    if (settings.viscosity_m2ps < 0.0)
        throw std::invalid_argument("FluidSolver: viscosity must be >= 0");
    if (!(settings.pressure_tolerance > 0.0))
        throw std::invalid_argument("FluidSolver: pressure_tolerance must be positive");
    m_impl->n = dims;
    m_impl->origin = origin_m;
    m_impl->h = cell_size_m;
    m_impl->set = settings;
    m_impl->init();
}

FluidSolver::~FluidSolver() = default;
FluidSolver::FluidSolver(FluidSolver&&) noexcept = default;
FluidSolver& FluidSolver::operator=(FluidSolver&&) noexcept = default;

const std::array<int, 3>& FluidSolver::dims() const { return m_impl->n; }
const openvdb::Vec3d& FluidSolver::origin() const { return m_impl->origin; }
double FluidSolver::cell_size() const { return m_impl->h; }
openvdb::Vec3d FluidSolver::domain_max() const
{
    const auto& n = m_impl->n;
    return m_impl->origin + Vec3d(n[0], n[1], n[2]) * m_impl->h;
}
const FluidSettings& FluidSolver::settings() const { return m_impl->set; }
const FluidStats& FluidSolver::stats() const { return m_impl->stats; }
FluidStats& FluidSolver::stats() { return m_impl->stats; }

void FluidSolver::set_boundary(Face face, const BoundaryCondition& bc)
{
    m_impl->bc[size_t(face)] = bc;
    m_impl->dirty = true;
}

const BoundaryCondition& FluidSolver::boundary(Face face) const { return m_impl->bc[size_t(face)]; }

size_t FluidSolver::set_solid_mask(const std::vector<uint8_t>& mask) { return m_impl->set_mask(mask); }

FluidSolverState FluidSolver::state() const
{
    const Impl& I = *m_impl;
    FluidSolverState s;
    s.solid = I.solid;
    for (int c = 0; c < 3; ++c) s.velocity.insert(s.velocity.end(), I.vel[c].v.begin(), I.vel[c].v.end());
    s.potential = I.ps.phi;
    s.stats = I.stats;
    return s;
}

void FluidSolver::set_state(const FluidSolverState& s)
{
    Impl& I = *m_impl;
    size_t faces = 0;
    for (int c = 0; c < 3; ++c) faces += I.vel[c].v.size();
    if (s.velocity.size() != faces)
        throw std::invalid_argument("FluidSolver::set_state: " + std::to_string(s.velocity.size()) +
                                    " face values, the grid has " + std::to_string(faces));
    I.set_mask(s.solid);  // checks its size; rebuilds the pressure system unless it is current
    if (s.potential.size() != I.ps.phi.size())
        throw std::invalid_argument("FluidSolver::set_state: " + std::to_string(s.potential.size()) +
                                    " potential values, the grid has " + std::to_string(I.ps.phi.size()));
    size_t offset = 0;
    for (int c = 0; c < 3; ++c) {
        std::copy_n(s.velocity.begin() + std::ptrdiff_t(offset), I.vel[c].v.size(), I.vel[c].v.begin());
        offset += I.vel[c].v.size();
    }
    I.ps.phi = s.potential;
    I.stats = s.stats;
    I.refresh();
}

namespace {

/// classify_solids' @a ground_continues (fluid.h), on a C-order mask of @a n cells.
void continue_ground(std::vector<uint8_t>& mask, const openvdb::Coord& n)
{
    const auto at = [&](int i, int j, int k) -> uint8_t& { return mask[(size_t(i) * n[1] + j) * n[2] + k]; };
    int lo[2] = {n[0], n[1]}, hi[2] = {-1, -1};
    for (int i = 0; i < n[0]; ++i)
        for (int j = 0; j < n[1]; ++j)
            for (int k = 0; k < n[2]; ++k)
                if (at(i, j, k)) {
                    lo[0] = std::min(lo[0], i), hi[0] = std::max(hi[0], i);
                    lo[1] = std::min(lo[1], j), hi[1] = std::max(hi[1], j);
                    break;
                }
    if (hi[0] < 0) return;
    // A rim with air down to the floor has no ground: the scene stands on the domain's floor.
    // A tenth of it may: a sheet's rounded corners leave the box's corner columns empty.
    // Where it has one, the ground goes on at the height most of the scene's columns stand on,
    // its snow included: the rim's own height lags, as snow slides off the edge.
    size_t rim = 0, rim_on_floor = 0;
    std::vector<int> runs;
    runs.reserve(size_t(hi[0] - lo[0] + 1) * size_t(hi[1] - lo[1] + 1));
    for (int i = lo[0]; i <= hi[0]; ++i)
        for (int j = lo[1]; j <= hi[1]; ++j) {
            int run = 0;
            while (run < n[2] && at(i, j, run)) ++run;
            runs.push_back(run);
            if (i == lo[0] || i == hi[0] || j == lo[1] || j == hi[1]) ++rim, rim_on_floor += run > 0;
        }
    if (10 * rim_on_floor < 9 * rim) return;
    std::nth_element(runs.begin(), runs.begin() + runs.size() / 2, runs.end());
    const int ground = runs[runs.size() / 2];
    // Only a floor at most a tenth as thick as it is wide reads as ground: a lone block standing
    // on the floor is an obstacle.
    const int narrower = std::min(hi[0] - lo[0], hi[1] - lo[1]) + 1;
    if (10 * ground > narrower) return;
    // Outside the box, and on its rim, whose empty corners would be pits in the ground.
    for (int i = 0; i < n[0]; ++i)
        for (int j = 0; j < n[1]; ++j)
            if (i <= lo[0] || i >= hi[0] || j <= lo[1] || j >= hi[1])
                for (int k = 0; k < ground; ++k) at(i, j, k) = 1;
}

} // namespace

size_t FluidSolver::classify_solids(const openvdb::FloatGrid& phi, double hysteresis_m, bool ground_continues)
{
    Impl& I = *m_impl;
    std::vector<uint8_t> mask(I.cell_count(), 0);
    const float band = float(std::max(0.0, hysteresis_m));
    const std::vector<uint8_t>& was = I.solid;
    const openvdb::math::Transform& xf = phi.transform();
    parallel_range(I.n[0], I.grain(), [&](int i0, int i1) {
        auto acc = phi.getConstAccessor();
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < I.n[1]; ++j)
                for (int k = 0; k < I.n[2]; ++k) {
                    const Vec3d p = I.origin + Vec3d(i + 0.5, j + 0.5, k + 0.5) * I.h;
                    const float v = openvdb::tools::BoxSampler::sample(acc, xf.worldToIndex(p));
                    const size_t c = I.cell(i, j, k);
                    const bool solid_before = band > 0.0f && c < was.size() && was[c] != 0;
                    mask[c] = (solid_before ? v < band : v < -band) ? 1 : 0;
                }
    });
    if (ground_continues) continue_ground(mask, openvdb::Coord(I.n[0], I.n[1], I.n[2]));
    return I.set_mask(mask);
}

const std::vector<uint8_t>& FluidSolver::solid_mask() const { return m_impl->solid; }

void FluidSolver::fill_velocity(const openvdb::Vec3d& velocity_mps)
{
    Impl& I = *m_impl;
    I.ensure_built();
    for (int c = 0; c < 3; ++c) {
        FaceField& f = I.vel[c];
        for (int i = 0; i < f.m[0]; ++i)
            for (int j = 0; j < f.m[1]; ++j)
                for (int k = 0; k < f.m[2]; ++k)
                    if (!I.fixed[c][f.idx(i, j, k)]) f.at(i, j, k) = velocity_mps[c];
    }
    I.enforce_fixed(I.vel);
    I.refresh();
}

double FluidSolver::max_stable_dt() const
{
    return m_impl->stable_dt();
}

double FluidSolver::step(double dt) { return m_impl->step(dt); }

bool FluidSolver::solve_steady(double tolerance, uint64_t max_steps)
{
    if (!(tolerance > 0.0)) throw std::invalid_argument("FluidSolver::solve_steady: tolerance must be positive");
    return m_impl->solve_steady(tolerance, max_steps);
}

uint64_t FluidSolver::average(uint64_t steps) { return m_impl->average(steps); }

void FluidSolver::project()
{
    Impl& I = *m_impl;
    I.ensure_built();
    I.project_field(I.vel);
    I.refresh();
}

void FluidSolver::set_interrupter(std::function<bool()> interrupter) { m_impl->interrupter = std::move(interrupter); }

openvdb::Vec3d FluidSolver::velocity(const openvdb::Vec3d& position_m) const
{
    const Impl& I = *m_impl;
    const Vec3d x = I.clamp_to_domain((position_m - I.origin) / I.h);
    return I.sample_velocity(I.vel, x);
}

double FluidSolver::max_speed() const { return m_impl->max_speed; }

openvdb::Vec3d FluidSolver::cell_velocity(int i, int j, int k) const
{
    const Impl& I = *m_impl;
    return Vec3d(0.5 * (I.vel[0].at(i, j, k) + I.vel[0].at(i + 1, j, k)),
                 0.5 * (I.vel[1].at(i, j, k) + I.vel[1].at(i, j + 1, k)),
                 0.5 * (I.vel[2].at(i, j, k) + I.vel[2].at(i, j, k + 1)));
}

double FluidSolver::potential(int i, int j, int k) const
{
    const Impl& I = *m_impl;
    return I.ps.phi.empty() ? 0.0 : I.ps.phi[I.cell(i, j, k)];
}

} // namespace snowpipe
