/// @file fluid_advection.cpp
/// @brief FluidSolver::Impl's advection step: the ghost layer, the RK2 back-traces, semi-Lagrangian
/// advection with the MacCormack / BFECC corrections, explicit viscosity and vorticity confinement.
#include "detail/fluid_impl.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace snowpipe {

/// @cond SNOWPIPE_INTERNAL
namespace {

using Vec3d = openvdb::Vec3d;
using detail::parallel_range;
using detail::sample_field;

} // namespace
/// @endcond

// ---- boundary handling ----------------------------------------------------------------

void FluidSolver::Impl::fill_ghosts(FaceField& f, int c) const
{
    for (int d = 0; d < 3; ++d) {
        const int a = (d + 1) % 3, b = (d + 2) % 3;
        for (int side = 0; side < 2; ++side) {
            const BoundaryCondition& B = bc[size_t(2 * d + side)];
            const int g = side ? f.m[d] : -1;
            const int in = side ? f.m[d] - 1 : 0;
            const bool dirichlet = B.kind == BoundaryKind::velocity;
            for (int ia = -1; ia <= f.m[a]; ++ia)
                for (int ib = -1; ib <= f.m[b]; ++ib) {
                    int gi[3], ii[3];
                    gi[d] = g; gi[a] = ia; gi[b] = ib;
                    ii[d] = in; ii[a] = ia; ii[b] = ib;
                    // The wall value at the ghost's height (a log profile varies along side faces);
                    // on the floor and the lid, at that face's own height.
                    const double z = d == 2 ? (side ? n[2] * h : 0.0) : (gi[2] + (c == 2 ? 0.0 : 0.5)) * h;
                    const double ub = B.velocity_mps[c] * B.profile(z);
                    const double vin = f.at(ii[0], ii[1], ii[2]);
                    double vg;
                    if (c == d) vg = vin;                       // normal: the boundary face value
                    else if (dirichlet) vg = 2.0 * ub - vin;    // tangential: the wall value at the face
                    else vg = vin;                              // slip / outflow: zero gradient
                    f.at(gi[0], gi[1], gi[2]) = vg;
                }
        }
    }
}

void FluidSolver::Impl::fill_all_ghosts(std::array<FaceField, 3>& F) const
{
    for (int c = 0; c < 3; ++c) fill_ghosts(F[c], c);
}

// ---- sampling ---------------------------------------------------------------------------

Vec3d FluidSolver::Impl::face_velocity(int c, const Vec3d& x) const
{
    const int ijk[3] = {int(x[0]), int(x[1]), int(x[2])};  // x = face index + 0.5 off-axis
    Vec3d u;
    for (int d = 0; d < 3; ++d) {
        const FaceField& f = vel[d];
        if (d == c) { u[d] = f.at(ijk[0], ijk[1], ijk[2]); continue; }
        int a[3] = {ijk[0], ijk[1], ijk[2]};
        a[c] -= 1;  // the c-axis: samples i_c - 1 and i_c; the d-axis: i_d and i_d + 1
        const size_t sc = f.s[size_t(c)], sd = f.s[size_t(d)];
        const double* p = f.v.data() + f.idx(a[0], a[1], a[2]);
        u[d] = 0.25 * (p[0] + p[sc] + p[sd] + p[sc + sd]);
    }
    return u;
}

Vec3d FluidSolver::Impl::trace_face(int c, const Vec3d& x, double dt_cells) const
{
    const Vec3d u1 = face_velocity(c, x);
    const Vec3d xm = clamp_to_domain(x + u1 * (0.5 * dt_cells));
    const Vec3d u2 = sample_velocity(vel, xm);
    return clamp_to_domain(x + u2 * dt_cells);
}

// ---- one step ---------------------------------------------------------------------------

void FluidSolver::Impl::advect(double dt)
{
    fill_all_ghosts(vel);
    const double dtc = dt / h;
    const AdvectionScheme scheme = set.advection;
    const bool corrected = scheme != AdvectionScheme::semi_lagrangian;
    for (int c = 0; c < 3; ++c) {
        const FaceField& src = vel[c];
        FaceField& dst = adv[c];
        dst.v = src.v;  // fixed faces keep their values
        for_free_faces(c, [&](size_t id, const Vec3d& x) {
            const Vec3d q = to_comp(c, trace_face(c, x, -dtc));
            dst.v[id] = corrected ? sample_field(src, q, &lo[c].v[id], &hi[c].v[id]) : sample_field(src, q);
        });
    }
    if (!corrected) return;
    fill_all_ghosts(adv);
    for (int c = 0; c < 3; ++c) {
        const FaceField& src = vel[c];
        FaceField& fwd = adv[c];
        FaceField& tmp = scratch[c];
        tmp.v = (scheme == AdvectionScheme::maccormack) ? fwd.v : src.v;
        // Trace the forward result back to time n: the round-trip error is 2x the error.
        for_free_faces(c, [&](size_t id, const Vec3d& x) {
            const double back = sample_field(fwd, to_comp(c, trace_face(c, x, dtc)));
            if (scheme == AdvectionScheme::maccormack) {
                const double v = fwd.v[id] + 0.5 * (src.v[id] - back);
                tmp.v[id] = (v < lo[c].v[id] || v > hi[c].v[id]) ? fwd.v[id] : v;
            } else {
                tmp.v[id] = src.v[id] + 0.5 * (src.v[id] - back);  // BFECC: error-compensated source
            }
        });
        if (scheme == AdvectionScheme::maccormack) {
            std::swap(fwd.v, tmp.v);
            continue;
        }
        fill_ghosts(tmp, c);
        for_free_faces(c, [&](size_t id, const Vec3d& x) {
            const double v = sample_field(tmp, to_comp(c, trace_face(c, x, -dtc)));
            if (v >= lo[c].v[id] && v <= hi[c].v[id]) fwd.v[id] = v;
        });
    }
}

void FluidSolver::Impl::diffuse(double dt)
{
    const double nu = set.viscosity_m2ps;
    if (!(nu > 0.0)) return;
    fill_all_ghosts(adv);
    const double a = dt * nu / (h * h);
    for (int c = 0; c < 3; ++c) {
        const FaceField& src = adv[c];
        FaceField& out = scratch[c];
        const std::vector<uint8_t>& fx = fixed[c];
        const size_t s0 = src.s[0], s1 = src.s[1];
        parallel_range(src.m[0], grain(), [&](int i0, int i1) {
            for (int i = i0; i < i1; ++i)
                for (int j = 0; j < src.m[1]; ++j)
                    for (int k = 0; k < src.m[2]; ++k) {
                        const size_t id = src.idx(i, j, k);
                        const double* p = src.v.data() + id;
                        if (fx[id]) { out.v[id] = *p; continue; }
                        const double lap = p[s0] + p[-long(s0)] + p[s1] + p[-long(s1)] + p[1] + p[-1] - 6.0 * p[0];
                        out.v[id] = p[0] + a * lap;
                    }
        });
        std::swap(adv[c].v, out.v);
    }
}

void FluidSolver::Impl::confine_vorticity(double dt)
{
    const double eps = set.vorticity_epsilon;
    if (!(eps > 0.0)) return;
    const size_t N = cell_count();
    std::vector<Vec3d>& uc = vort_uc;
    std::vector<Vec3d>& w = vort_w;
    std::vector<Vec3d>& f = vort_f;
    std::vector<double>& wm = vort_wm;
    uc.resize(N);  // uc, w and wm are written in full below
    w.resize(N);
    wm.resize(N);
    f.assign(N, Vec3d(0.0));  // cells that get no force keep zero
    auto face = [&](int c, int i, int j, int k) { return adv[c].at(i, j, k); };
    parallel_range(n[0], grain(), [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < n[1]; ++j)
                for (int k = 0; k < n[2]; ++k)
                    uc[cell(i, j, k)] = Vec3d(0.5 * (face(0, i, j, k) + face(0, i + 1, j, k)),
                                              0.5 * (face(1, i, j, k) + face(1, i, j + 1, k)),
                                              0.5 * (face(2, i, j, k) + face(2, i, j, k + 1)));
    });
    // Central differences, one-sided at the domain edges.
    auto diff = [&](auto&& get, int i, int j, int k, int d) {
        int a[3] = {i, j, k}, b[3] = {i, j, k};
        a[d] = std::max(0, a[d] - 1);
        b[d] = std::min(n[d] - 1, b[d] + 1);
        const double span = double(b[d] - a[d]) * h;
        return span > 0.0 ? (get(b[0], b[1], b[2]) - get(a[0], a[1], a[2])) / span : decltype(get(i, j, k))(0.0);
    };
    parallel_range(n[0], grain(), [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < n[1]; ++j)
                for (int k = 0; k < n[2]; ++k) {
                    auto U = [&](int a, int b, int c) { return uc[cell(a, b, c)]; };
                    const Vec3d dx = diff(U, i, j, k, 0), dy = diff(U, i, j, k, 1), dz = diff(U, i, j, k, 2);
                    const Vec3d om(dy[2] - dz[1], dz[0] - dx[2], dx[1] - dy[0]);
                    w[cell(i, j, k)] = om;
                    wm[cell(i, j, k)] = om.length();
                }
    });
    parallel_range(n[0], grain(), [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < n[1]; ++j)
                for (int k = 0; k < n[2]; ++k) {
                    const size_t c = cell(i, j, k);
                    if (solid[c]) continue;
                    auto M = [&](int a, int b, int cc) { return wm[cell(a, b, cc)]; };
                    Vec3d g(diff(M, i, j, k, 0), diff(M, i, j, k, 1), diff(M, i, j, k, 2));
                    const double gl = g.length();
                    if (gl < 1e-12) continue;
                    g /= gl;
                    f[c] = g.cross(w[c]) * (eps * h);
                }
    });
    for (int c = 0; c < 3; ++c) {
        FaceField& F = adv[c];
        for_free_face_indices(c, [&](size_t id, const int* at) {
            int ijk[3] = {at[0], at[1], at[2]};
            double s = 0.0;
            int cnt = 0;
            if (ijk[c] < n[c]) { s += f[cell(ijk[0], ijk[1], ijk[2])][c]; ++cnt; }
            ijk[c] -= 1;
            if (ijk[c] >= 0) { s += f[cell(ijk[0], ijk[1], ijk[2])][c]; ++cnt; }
            if (cnt) F.v[id] += dt * s / double(cnt);
        });
    }
}

} // namespace snowpipe
