/// @file fluid_pressure.cpp
/// @brief Pressure system construction and the multigrid / MIC(0) / Jacobi preconditioners.
#include "fluid_pressure.h"

#include "detail/fluid_grid.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace snowpipe::detail {

/// @cond SNOWPIPE_INTERNAL
namespace {

void build_level(PLevel& L, const std::array<int, 3>& n, std::vector<uint8_t> fluid,
                 const std::array<bool, 6>& outflow, const std::vector<size_t>& pins)
{
    L.n = n;
    L.s1 = size_t(n[2]);
    L.s0 = size_t(n[1]) * size_t(n[2]);
    L.count = size_t(n[0]) * L.s0;
    L.fluid = std::move(fluid);
    L.nb.assign(L.count, 0);
    L.diag.assign(L.count, 0.0);
    L.x.assign(L.count, 0.0);
    L.b.assign(L.count, 0.0);
    L.r.assign(L.count, 0.0);
    for (int i = 0; i < n[0]; ++i)
        for (int j = 0; j < n[1]; ++j)
            for (int k = 0; k < n[2]; ++k) {
                const size_t c = L.idx(i, j, k);
                if (!L.fluid[c]) continue;
                const int ijk[3] = {i, j, k};
                const size_t st[3] = {L.s0, L.s1, 1};
                uint8_t bits = 0;
                double diag = 0.0;
                for (int d = 0; d < 3; ++d) {
                    // minus side
                    if (ijk[d] > 0) {
                        if (L.fluid[c - st[d]]) { bits |= uint8_t(1u << (2 * d)); diag += 1.0; }
                    } else if (outflow[2 * d]) {
                        diag += 1.0;
                    }
                    // plus side
                    if (ijk[d] < n[d] - 1) {
                        if (L.fluid[c + st[d]]) { bits |= uint8_t(1u << (2 * d + 1)); diag += 1.0; }
                    } else if (outflow[2 * d + 1]) {
                        diag += 1.0;
                    }
                }
                L.nb[c] = bits;
                L.diag[c] = diag;
            }
    for (size_t p : pins)
        if (p < L.count && L.fluid[p]) L.diag[p] += 1.0;
}

/// One red (color 0) or black (color 1) Gauss-Seidel half sweep of A x = b.
void level_rbgs(PLevel& L, int color, int grain)
{
    const int nx = L.n[0], ny = L.n[1], nz = L.n[2];
    const size_t s0 = L.s0, s1 = L.s1;
    std::vector<double>& x = L.x;
    parallel_range(nx, grain, [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < ny; ++j)
                for (int k = ((i + j + color) & 1); k < nz; k += 2) {
                    const size_t c = size_t(i) * s0 + size_t(j) * s1 + size_t(k);
                    if (!L.fluid[c]) continue;
                    const uint8_t m = L.nb[c];
                    double s = L.b[c];
                    if (m & kXm) s += x[c - s0];
                    if (m & kXp) s += x[c + s0];
                    if (m & kYm) s += x[c - s1];
                    if (m & kYp) s += x[c + s1];
                    if (m & kZm) s += x[c - 1];
                    if (m & kZp) s += x[c + 1];
                    x[c] = s / L.diag[c];
                }
    });
}

void level_build_dense(PLevel& L)
{
    L.dense = true;
    L.dense_of.assign(L.count, -1);
    L.dense_cells.clear();
    for (size_t c = 0; c < L.count; ++c)
        if (L.fluid[c]) {
            L.dense_of[c] = int(L.dense_cells.size());
            L.dense_cells.push_back(c);
        }
    const size_t m = L.dense_cells.size();
    std::vector<double>& A = L.chol;
    A.assign(m * m, 0.0);
    const long st[6] = {-long(L.s0), long(L.s0), -long(L.s1), long(L.s1), -1, 1};
    for (size_t a = 0; a < m; ++a) {
        const size_t c = L.dense_cells[a];
        A[a * m + a] = L.diag[c];
        for (int bit = 0; bit < 6; ++bit)
            if (L.nb[c] & (1u << bit)) {
                const size_t nbr = size_t(long(c) + st[bit]);
                A[a * m + size_t(L.dense_of[nbr])] = -1.0;
            }
    }
    // In-place Cholesky, lower triangle.
    for (size_t j = 0; j < m; ++j) {
        double d = A[j * m + j];
        for (size_t k = 0; k < j; ++k) d -= A[j * m + k] * A[j * m + k];
        d = std::sqrt(std::max(d, 1e-300));
        A[j * m + j] = d;
        for (size_t i = j + 1; i < m; ++i) {
            double s = A[i * m + j];
            for (size_t k = 0; k < j; ++k) s -= A[i * m + k] * A[j * m + k];
            A[i * m + j] = s / d;
        }
    }
}

void level_solve_dense(PLevel& L)
{
    const size_t m = L.dense_cells.size();
    const std::vector<double>& A = L.chol;
    std::vector<double> y(m);
    for (size_t i = 0; i < m; ++i) {
        double s = L.b[L.dense_cells[i]];
        for (size_t k = 0; k < i; ++k) s -= A[i * m + k] * y[k];
        y[i] = s / A[i * m + i];
    }
    for (size_t ii = m; ii-- > 0;) {
        double s = y[ii];
        for (size_t k = ii + 1; k < m; ++k) s -= A[k * m + ii] * y[k];
        y[ii] = s / A[ii * m + ii];
    }
    std::fill(L.x.begin(), L.x.end(), 0.0);
    for (size_t i = 0; i < m; ++i) L.x[L.dense_cells[i]] = y[i];
}

/// Symmetric V-cycle: x_l ~ A_l^-1 b_l, from x_l = 0.
void vcycle(PressureSystem& ps, size_t l, int grain)
{
    PLevel& L = ps.levels[l];
    if (L.dense) {
        level_solve_dense(L);
        return;
    }
    std::fill(L.x.begin(), L.x.end(), 0.0);
    constexpr int kSweeps = 2;
    for (int s = 0; s < kSweeps; ++s) {
        level_rbgs(L, 0, grain);
        level_rbgs(L, 1, grain);
    }
    level_apply(L, L.x, L.r, grain);
    for (size_t c = 0; c < L.count; ++c) L.r[c] = L.fluid[c] ? L.b[c] - L.r[c] : 0.0;
    PLevel& C = ps.levels[l + 1];
    // Restriction: half the sum of the (up to 8) children, the transpose of constant prolongation.
    parallel_range(C.n[0], grain, [&](int I0, int I1) {
        for (int I = I0; I < I1; ++I)
            for (int J = 0; J < C.n[1]; ++J)
                for (int K = 0; K < C.n[2]; ++K) {
                    const size_t cc = C.idx(I, J, K);
                    if (!C.fluid[cc]) { C.b[cc] = 0.0; continue; }
                    double s = 0.0;
                    for (int a = 2 * I; a < std::min(2 * I + 2, L.n[0]); ++a)
                        for (int b = 2 * J; b < std::min(2 * J + 2, L.n[1]); ++b)
                            for (int c = 2 * K; c < std::min(2 * K + 2, L.n[2]); ++c)
                                s += L.r[L.idx(a, b, c)];
                    C.b[cc] = 0.5 * s;
                }
    });
    vcycle(ps, l + 1, grain);
    parallel_range(L.n[0], grain, [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < L.n[1]; ++j)
                for (int k = 0; k < L.n[2]; ++k) {
                    const size_t c = L.idx(i, j, k);
                    if (L.fluid[c]) L.x[c] += C.x[C.idx(i / 2, j / 2, k / 2)];
                }
    });
    for (int s = 0; s < kSweeps; ++s) {
        level_rbgs(L, 1, grain);
        level_rbgs(L, 0, grain);
    }
}

void build_mic(PressureSystem& ps)
{
    const PLevel& L = ps.levels[0];
    constexpr double tau = 0.97, sigma = 0.25;
    ps.mic.assign(L.count, 0.0);
    const size_t st[3] = {L.s0, L.s1, 1};
    for (size_t c = 0; c < L.count; ++c) {
        if (!L.fluid[c]) continue;
        double e = L.diag[c];
        for (int d = 0; d < 3; ++d) {
            if (!(L.nb[c] & (1u << (2 * d)))) continue;
            const size_t n = c - st[d];
            const double pn = ps.mic[n];
            int others = 0;
            for (int d2 = 0; d2 < 3; ++d2)
                if (d2 != d && (L.nb[n] & (1u << (2 * d2 + 1)))) ++others;
            e -= pn * pn + tau * double(others) * pn * pn;
        }
        if (e < sigma * L.diag[c]) e = L.diag[c];
        ps.mic[c] = 1.0 / std::sqrt(e);
    }
}

void apply_mic(const PressureSystem& ps, const std::vector<double>& r, std::vector<double>& z,
               std::vector<double>& q)
{
    const PLevel& L = ps.levels[0];
    const size_t st[3] = {L.s0, L.s1, 1};
    for (size_t c = 0; c < L.count; ++c) {
        if (!L.fluid[c]) { q[c] = 0.0; continue; }
        double t = r[c];
        for (int d = 0; d < 3; ++d)
            if (L.nb[c] & (1u << (2 * d))) t += ps.mic[c - st[d]] * q[c - st[d]];
        q[c] = t * ps.mic[c];
    }
    for (size_t c = L.count; c-- > 0;) {
        if (!L.fluid[c]) { z[c] = 0.0; continue; }
        double t = q[c];
        for (int d = 0; d < 3; ++d)
            if (L.nb[c] & (1u << (2 * d + 1))) t += ps.mic[c] * z[c + st[d]];
        z[c] = t * ps.mic[c];
    }
}

} // namespace
/// @endcond

/// y = A x on a level.
void level_apply(const PLevel& L, const std::vector<double>& x, std::vector<double>& y, int grain)
{
    const int nx = L.n[0], ny = L.n[1], nz = L.n[2];
    const size_t s0 = L.s0, s1 = L.s1;
    parallel_range(nx, grain, [&](int i0, int i1) {
        for (int i = i0; i < i1; ++i)
            for (int j = 0; j < ny; ++j)
                for (int k = 0; k < nz; ++k) {
                    const size_t c = size_t(i) * s0 + size_t(j) * s1 + size_t(k);
                    if (!L.fluid[c]) { y[c] = 0.0; continue; }
                    const uint8_t m = L.nb[c];
                    double s = L.diag[c] * x[c];
                    if (m & kXm) s -= x[c - s0];
                    if (m & kXp) s -= x[c + s0];
                    if (m & kYm) s -= x[c - s1];
                    if (m & kYp) s -= x[c + s1];
                    if (m & kZm) s -= x[c - 1];
                    if (m & kZp) s -= x[c + 1];
                    y[c] = s;
                }
    });
}

void build_pressure_system(PressureSystem& ps, const std::array<int, 3>& n, const std::vector<uint8_t>& fluid,
                           const std::array<bool, 6>& outflow, Preconditioner preconditioner)
{
    const size_t N = fluid.size();
    // Connected components; a component with no outflow face is singular and gets pinned.
    ps.comp.assign(N, -1);
    ps.comp_singular.clear();
    std::vector<size_t> pins, stack;
    const size_t st[3] = {size_t(n[1]) * size_t(n[2]), size_t(n[2]), 1};
    for (size_t seed = 0; seed < N; ++seed) {
        if (!fluid[seed] || ps.comp[seed] >= 0) continue;
        const int id = int(ps.comp_singular.size());
        bool open = false;
        stack.assign(1, seed);
        ps.comp[seed] = id;
        while (!stack.empty()) {
            const size_t c = stack.back();
            stack.pop_back();
            const int ijk[3] = {int(c / st[0]), int((c / st[1]) % size_t(n[1])), int(c % size_t(n[2]))};
            for (int d = 0; d < 3; ++d) {
                if (ijk[d] > 0) {
                    const size_t o = c - st[d];
                    if (fluid[o] && ps.comp[o] < 0) { ps.comp[o] = id; stack.push_back(o); }
                } else if (outflow[size_t(2 * d)]) open = true;
                if (ijk[d] < n[d] - 1) {
                    const size_t o = c + st[d];
                    if (fluid[o] && ps.comp[o] < 0) { ps.comp[o] = id; stack.push_back(o); }
                } else if (outflow[size_t(2 * d + 1)]) open = true;
            }
        }
        ps.comp_singular.push_back(open ? 0 : 1);
        if (!open) pins.push_back(seed);
    }
    ps.any_singular = !pins.empty();
    ps.comp_sum.assign(ps.comp_singular.size(), 0.0);
    ps.comp_count.assign(ps.comp_singular.size(), 0.0);

    ps.levels.clear();
    ps.levels.emplace_back();
    build_level(ps.levels[0], n, fluid, outflow, pins);
    // Coarsen until the level is small enough for a dense Cholesky solve.
    constexpr size_t kDense = 512;
    while (ps.levels.back().count > kDense) {
        const PLevel& F = ps.levels.back();
        if (F.n[0] == 1 && F.n[1] == 1 && F.n[2] == 1) break;
        const std::array<int, 3> nc = {(F.n[0] + 1) / 2, (F.n[1] + 1) / 2, (F.n[2] + 1) / 2};
        const size_t Nc = size_t(nc[0]) * size_t(nc[1]) * size_t(nc[2]);
        std::vector<uint8_t> cf(Nc, 0);
        for (int i = 0; i < F.n[0]; ++i)
            for (int j = 0; j < F.n[1]; ++j)
                for (int k = 0; k < F.n[2]; ++k)
                    if (F.fluid[F.idx(i, j, k)])
                        cf[(size_t(i / 2) * size_t(nc[1]) + size_t(j / 2)) * size_t(nc[2]) + size_t(k / 2)] = 1;
        std::vector<size_t> cpins;
        for (size_t p : pins) {
            const int i = int(p / F.s0), j = int((p / F.s1) % size_t(F.n[1])), k = int(p % size_t(F.n[2]));
            cpins.push_back((size_t(i / 2) * size_t(nc[1]) + size_t(j / 2)) * size_t(nc[2]) + size_t(k / 2));
        }
        pins = cpins;
        ps.levels.emplace_back();
        build_level(ps.levels.back(), nc, std::move(cf), outflow, pins);
    }
    level_build_dense(ps.levels.back());
    if (preconditioner == Preconditioner::mic0) build_mic(ps);
    ps.phi.resize(N, 0.0);
    for (size_t c = 0; c < N; ++c) if (!fluid[c]) ps.phi[c] = 0.0;
    for (auto* v : {&ps.rhs, &ps.r, &ps.z, &ps.p, &ps.q}) v->assign(N, 0.0);
}

void precondition(PressureSystem& ps, Preconditioner preconditioner, const std::vector<double>& r,
                  std::vector<double>& z, int grain)
{
    const PLevel& L = ps.levels[0];
    switch (preconditioner) {
    case Preconditioner::multigrid: {
        PLevel& L0 = ps.levels[0];
        L0.b = r;
        vcycle(ps, 0, grain);
        z = L0.x;
        break;
    }
    case Preconditioner::mic0:
        apply_mic(ps, r, z, ps.q);
        break;
    case Preconditioner::jacobi:
        for (size_t c = 0; c < L.count; ++c) z[c] = L.fluid[c] ? r[c] / L.diag[c] : 0.0;
        break;
    }
}

} // namespace snowpipe::detail
