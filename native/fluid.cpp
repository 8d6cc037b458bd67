/// @file fluid.cpp
/// @brief Stam stable fluids on a MAC grid with an MGPCG / MIC(0)-PCG pressure projection.
///
/// Kept light on purpose: a plain dense grid in std::vector, TBB parallel_for, and only
/// openvdb.h plus Interpolation.h (BoxSampler) from OpenVDB.
#include "fluid.h"

#include <openvdb/tools/Interpolation.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace snowpipe {

/// @cond SNOWPIPE_INTERNAL
namespace {

using Vec3d = openvdb::Vec3d;

// ------------------------------------------------------------------------------------------
// Deterministic parallel helpers

/// Calls f(begin, end) over [0, n) in TBB tasks of @a grain items (grain <= 0: one serial call).
template <class F>
void parallel_range(int n, int grain, const F& f)
{
    if (n <= 0) return;
    if (grain <= 0 || n == 1) {
        f(0, n);
        return;
    }
    tbb::parallel_for(tbb::blocked_range<int>(0, n, size_t(grain)),
                      [&](const tbb::blocked_range<int>& r) { f(r.begin(), r.end()); });
}

constexpr size_t kReduceChunk = 4096;

/// f(begin, end) for each fixed chunk of [0, n), in chunk order: the chunks, not the threads,
/// decide the partial results, so reductions over them are thread-count independent.
template <class F>
std::vector<double> chunk_partials(size_t n, int grain, const F& f)
{
    const size_t chunks = (n + kReduceChunk - 1) / kReduceChunk;
    std::vector<double> partial(chunks, 0.0);
    auto body = [&](size_t c0, size_t c1) {
        for (size_t c = c0; c < c1; ++c)
            partial[c] = f(c * kReduceChunk, std::min(n, (c + 1) * kReduceChunk));
    };
    if (grain <= 0 || chunks <= 1) {
        body(0, chunks);
    } else {
        tbb::parallel_for(tbb::blocked_range<size_t>(0, chunks, 1),
                          [&](const tbb::blocked_range<size_t>& r) { body(r.begin(), r.end()); });
    }
    return partial;
}

/// Sum of f over the chunks, added in chunk order.
template <class F>
double parallel_sum(size_t n, int grain, const F& f)
{
    double s = 0.0;
    for (double p : chunk_partials(n, grain, f)) s += p;
    return s;
}

/// Max of f over the chunks (at least 0).
template <class F>
double parallel_max(size_t n, int grain, const F& f)
{
    double m = 0.0;
    for (double p : chunk_partials(n, grain, f)) m = std::max(m, p);
    return m;
}

// ------------------------------------------------------------------------------------------
// Face-velocity storage with one ghost layer on every side

/// Samples of one velocity component, indices -1..m[d] per axis (0..m[d]-1 are real samples).
struct FaceField {
    std::array<int, 3> m{0, 0, 0};
    std::array<size_t, 3> s{0, 0, 0};
    std::vector<double> v;

    void resize(int a, int b, int c)
    {
        m = {a, b, c};
        s[2] = 1;
        s[1] = size_t(c + 2);
        s[0] = size_t(b + 2) * size_t(c + 2);
        v.assign(size_t(a + 2) * s[0], 0.0);
    }
    size_t idx(int i, int j, int k) const
    {
        return size_t(i + 1) * s[0] + size_t(j + 1) * s[1] + size_t(k + 1);
    }
    double& at(int i, int j, int k) { return v[idx(i, j, k)]; }
    double at(int i, int j, int k) const { return v[idx(i, j, k)]; }
};

/// Trilinear sample of component field @a f at @a q, given in the field's own index space
/// (sample (i, j, k) sits at q = (i, j, k)); clamped to the ghost layer. Optionally returns the
/// min/max of the eight stencil values (MacCormack clamping).
__attribute__((always_inline)) inline double sample_field(const FaceField& f, const Vec3d& q,
                                                          double* lo = nullptr, double* hi = nullptr)
{
    size_t base = 0;
    double t[3];
    for (int d = 0; d < 3; ++d) {
        // x + 1 >= 0 after clamping, so truncation is floor.
        const double x1 = std::min(std::max(q[d] + 1.0, 0.0), double(f.m[d] + 1));
        int i = std::min(int(x1), f.m[d]);  // padded index of the lower sample, 0..m
        t[d] = x1 - double(i);
        base += size_t(i) * f.s[d];
    }
    const double* p = f.v.data() + base;
    const size_t s0 = f.s[0], s1 = f.s[1];
    const double c000 = p[0], c001 = p[1], c010 = p[s1], c011 = p[s1 + 1];
    const double c100 = p[s0], c101 = p[s0 + 1], c110 = p[s0 + s1], c111 = p[s0 + s1 + 1];
    if (lo) {
        *lo = std::min(std::min(std::min(c000, c001), std::min(c010, c011)),
                       std::min(std::min(c100, c101), std::min(c110, c111)));
        *hi = std::max(std::max(std::max(c000, c001), std::max(c010, c011)),
                       std::max(std::max(c100, c101), std::max(c110, c111)));
    }
    const double c00 = c000 + (c001 - c000) * t[2];
    const double c01 = c010 + (c011 - c010) * t[2];
    const double c10 = c100 + (c101 - c100) * t[2];
    const double c11 = c110 + (c111 - c110) * t[2];
    const double c0 = c00 + (c01 - c00) * t[1];
    const double c1 = c10 + (c11 - c10) * t[1];
    return c0 + (c1 - c0) * t[0];
}

/// Offset of component c's samples from the cell corner, in cells.
inline double comp_offset(int c, int d) { return c == d ? 0.0 : 0.5; }

// ------------------------------------------------------------------------------------------
// Pressure system: A phi = b with A = (number of open faces) - (open neighbours), i.e. -h^2 Lap

enum NeighbourBit : uint8_t { kXm = 1, kXp = 2, kYm = 4, kYp = 8, kZm = 16, kZp = 32 };

struct PLevel {
    std::array<int, 3> n{0, 0, 0};
    size_t count = 0;
    size_t s0 = 0, s1 = 0;
    std::vector<uint8_t> fluid;
    std::vector<uint8_t> nb;  ///< NeighbourBit set: connected to that neighbour
    std::vector<double> diag;
    std::vector<double> x, b, r;
    // coarsest level: dense Cholesky over its fluid cells
    bool dense = false;
    std::vector<int> dense_of;
    std::vector<size_t> dense_cells;
    std::vector<double> chol;

    size_t idx(int i, int j, int k) const { return size_t(i) * s0 + size_t(j) * s1 + size_t(k); }
};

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

struct PressureSystem {
    std::vector<PLevel> levels;
    std::vector<int> comp;                  ///< component id per fluid cell, -1 elsewhere
    std::vector<uint8_t> comp_singular;     ///< per component: no outflow face (pinned)
    bool any_singular = false;
    std::vector<double> mic;                ///< MIC(0) factor on level 0
    std::vector<double> phi, rhs, r, z, p, q;
    std::vector<double> comp_sum, comp_count;
};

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

// ------------------------------------------------------------------------------------------
// FluidSolver::Impl

struct FluidSolver::Impl {
    std::array<int, 3> n{1, 1, 1};
    Vec3d origin{0.0};
    double h = 1.0;
    FluidSettings set;
    FluidStats stats;
    std::array<BoundaryCondition, 6> bc;
    std::vector<uint8_t> solid;
    std::array<FaceField, 3> vel, adv, scratch, lo, hi;
    std::array<std::vector<uint8_t>, 3> fixed;  ///< per face: 0 free, 1 fixed 0, 2 fixed to the boundary value
    PressureSystem ps;
    bool dirty = true;
    double max_speed = 0.0;
    std::function<bool()> interrupter;

    size_t cell(int i, int j, int k) const
    {
        return (size_t(i) * size_t(n[1]) + size_t(j)) * size_t(n[2]) + size_t(k);
    }
    size_t cell_count() const { return size_t(n[0]) * size_t(n[1]) * size_t(n[2]); }
    int grain() const { return set.grain_size; }

    void init()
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

    void rebuild()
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
                            flag = (lo_fluid && hi_fluid) ? 0 : 1;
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
        if (set.preconditioner == Preconditioner::mic0) build_mic(ps);
        ps.phi.resize(N, 0.0);
        for (size_t c = 0; c < N; ++c) if (!fluid[c]) ps.phi[c] = 0.0;
        for (auto* v : {&ps.rhs, &ps.r, &ps.z, &ps.p, &ps.q}) v->assign(N, 0.0);
        dirty = false;
        enforce_fixed(vel);
        refresh();
    }

    void ensure_built()
    {
        if (dirty) rebuild();
    }

    // ---- boundary handling ----------------------------------------------------------------

    double fixed_value(int c, const int ijk[3], uint8_t flag) const
    {
        if (flag != 2) return 0.0;
        const int face = 2 * c + (ijk[c] == 0 ? 0 : 1);
        return bc[size_t(face)].velocity_mps[c];
    }

    void enforce_fixed(std::array<FaceField, 3>& F) const
    {
        for (int c = 0; c < 3; ++c) {
            FaceField& f = F[c];
            const std::vector<uint8_t>& fx = fixed[c];
            parallel_range(f.m[0], grain(), [&](int i0, int i1) {
                for (int i = i0; i < i1; ++i)
                    for (int j = 0; j < f.m[1]; ++j)
                        for (int k = 0; k < f.m[2]; ++k) {
                            const size_t id = f.idx(i, j, k);
                            if (fx[id]) {
                                const int ijk[3] = {i, j, k};
                                f.v[id] = fixed_value(c, ijk, fx[id]);
                            }
                        }
            });
        }
    }

    /// Fill the ghost layer of component @a c (x, then y, then z, so edges and corners are set).
    void fill_ghosts(FaceField& f, int c) const
    {
        for (int d = 0; d < 3; ++d) {
            const int a = (d + 1) % 3, b = (d + 2) % 3;
            for (int side = 0; side < 2; ++side) {
                const BoundaryCondition& B = bc[size_t(2 * d + side)];
                const int g = side ? f.m[d] : -1;
                const int in = side ? f.m[d] - 1 : 0;
                const bool dirichlet = B.kind == BoundaryKind::velocity;
                const double ub = B.velocity_mps[c];
                for (int ia = -1; ia <= f.m[a]; ++ia)
                    for (int ib = -1; ib <= f.m[b]; ++ib) {
                        int gi[3], ii[3];
                        gi[d] = g; gi[a] = ia; gi[b] = ib;
                        ii[d] = in; ii[a] = ia; ii[b] = ib;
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

    void fill_all_ghosts(std::array<FaceField, 3>& F) const
    {
        for (int c = 0; c < 3; ++c) fill_ghosts(F[c], c);
    }

    // ---- sampling ---------------------------------------------------------------------------

    /// Velocity (m/s) at @a x given in cell units from the origin, from field F (ghosts filled).
    Vec3d sample_velocity(const std::array<FaceField, 3>& F, const Vec3d& x) const
    {
        Vec3d u;
        for (int c = 0; c < 3; ++c) {
            const Vec3d q(x[0] - comp_offset(c, 0), x[1] - comp_offset(c, 1), x[2] - comp_offset(c, 2));
            u[c] = sample_field(F[c], q);
        }
        return u;
    }

    Vec3d clamp_to_domain(const Vec3d& x) const
    {
        return Vec3d(std::min(std::max(x[0], 0.0), double(n[0])),
                     std::min(std::max(x[1], 0.0), double(n[1])),
                     std::min(std::max(x[2], 0.0), double(n[2])));
    }

    /// vel at face id of component c (equal to sample_velocity there, without the trilinear cost):
    /// its own sample, and the mean of the four nearest samples of each other component.
    Vec3d face_velocity(int c, const Vec3d& x) const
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

    /// RK2 trace from face x (cell units) of component c over dt_cells through the old field.
    Vec3d trace_face(int c, const Vec3d& x, double dt_cells) const
    {
        const Vec3d u1 = face_velocity(c, x);
        const Vec3d xm = clamp_to_domain(x + u1 * (0.5 * dt_cells));
        const Vec3d u2 = sample_velocity(vel, xm);
        return clamp_to_domain(x + u2 * dt_cells);
    }

    /// RK2 trace from x (cell units) over dt * sign through the old field.
    Vec3d trace(const Vec3d& x, double dt_cells) const
    {
        const Vec3d u1 = sample_velocity(vel, x);
        const Vec3d xm = clamp_to_domain(x + u1 * (0.5 * dt_cells));
        const Vec3d u2 = sample_velocity(vel, xm);
        return clamp_to_domain(x + u2 * dt_cells);
    }

    /// Re-fill vel's ghost layer (velocity() reads it) and the max-speed bound after a change.
    void refresh()
    {
        fill_all_ghosts(vel);
        update_max_speed();
    }

    void update_max_speed()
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
            for (const auto& b : bc) mb = std::max(mb, std::abs(b.velocity_mps[c]));
            m = std::max(m, mb);
            s2 += m * m;
        }
        max_speed = std::sqrt(s2);
    }

    // ---- one step ---------------------------------------------------------------------------

    /// Calls f(id, ijk) for every free (not fixed) face of component c; every face field of
    /// component c (vel, adv, a projection's target) shares vel[c]'s layout, so id indexes any.
    template <class F>
    void for_free_face_indices(int c, const F& f) const
    {
        const FaceField& g = vel[c];
        const std::vector<uint8_t>& fx = fixed[c];
        parallel_range(g.m[0], grain(), [&](int i0, int i1) {
            for (int i = i0; i < i1; ++i)
                for (int j = 0; j < g.m[1]; ++j)
                    for (int k = 0; k < g.m[2]; ++k) {
                        const size_t id = g.idx(i, j, k);
                        if (fx[id]) continue;
                        int ijk[3] = {i, j, k};
                        f(id, ijk);
                    }
        });
    }

    /// Calls f(id, x) for every free face of component c, x its position in cell units.
    template <class F>
    void for_free_faces(int c, const F& f) const
    {
        for_free_face_indices(c, [&](size_t id, const int* ijk) {
            f(id, Vec3d(ijk[0] + comp_offset(c, 0), ijk[1] + comp_offset(c, 1), ijk[2] + comp_offset(c, 2)));
        });
    }

    static Vec3d to_comp(int c, const Vec3d& x)
    {
        return Vec3d(x[0] - comp_offset(c, 0), x[1] - comp_offset(c, 1), x[2] - comp_offset(c, 2));
    }

    /// adv = A(vel): semi-Lagrangian (RK2 back-trace, trilinear), optionally corrected by
    /// MacCormack or BFECC; both fall back to the semi-Lagrangian value where the corrected one
    /// leaves the range of the eight samples the back-trace landed among (Selle et al. 2008).
    void advect(double dt)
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

    void diffuse(double dt)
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

    /// Fedkiw-Stam-Jensen vorticity confinement f = eps h (N x omega), from the advected field.
    void confine_vorticity(double dt)
    {
        const double eps = set.vorticity_epsilon;
        if (!(eps > 0.0)) return;
        const size_t N = cell_count();
        std::vector<Vec3d> uc(N), w(N), f(N, Vec3d(0.0));
        std::vector<double> wm(N);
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

    // ---- projection -------------------------------------------------------------------------

    double dot(const std::vector<double>& a, const std::vector<double>& b) const
    {
        return parallel_sum(a.size(), grain(), [&](size_t s, size_t e) {
            double t = 0.0;
            for (size_t i = s; i < e; ++i) t += a[i] * b[i];
            return t;
        });
    }

    void precondition(const std::vector<double>& r, std::vector<double>& z)
    {
        const PLevel& L = ps.levels[0];
        switch (set.preconditioner) {
        case Preconditioner::multigrid: {
            PLevel& L0 = ps.levels[0];
            L0.b = r;
            vcycle(ps, 0, grain());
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

    /// Divergence-free projection of F (in place).
    void project_field(std::array<FaceField, 3>& F)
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

    /// PCG on A phi = rhs, warm-started from the last phi.
    void solve_pressure()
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
        precondition(r, z);
        p = z;
        double rz = dot(r, z);
        int it = 0;
        const int max_it = std::max(1, set.pressure_max_iterations);
        while (it < max_it) {
            level_apply(L, p, q, grain());
            const double pq = dot(p, q);
            if (!(pq > 0.0)) break;
            const double alpha = rz / pq;
            parallel_range(int((N + kReduceChunk - 1) / kReduceChunk), grain(), [&](int c0, int c1) {
                for (size_t c = size_t(c0) * kReduceChunk; c < std::min(N, size_t(c1) * kReduceChunk); ++c) {
                    x[c] += alpha * p[c];
                    r[c] -= alpha * q[c];
                }
            });
            ++it;
            rnorm = std::sqrt(dot(r, r));
            if (rnorm <= target) break;
            precondition(r, z);
            const double rz_new = dot(r, z);
            const double beta = rz_new / rz;
            rz = rz_new;
            parallel_range(int((N + kReduceChunk - 1) / kReduceChunk), grain(), [&](int c0, int c1) {
                for (size_t c = size_t(c0) * kReduceChunk; c < std::min(N, size_t(c1) * kReduceChunk); ++c)
                    p[c] = z[c] + beta * p[c];
            });
        }
        stats.pressure_iterations = it;
        stats.pressure_iterations_total += uint64_t(it);
        stats.pressure_residual = rnorm / bnorm;
        stats.pressure_converged = rnorm <= target;
    }

    // ---- driver -----------------------------------------------------------------------------

    double stable_dt() const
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

    double step(double dt)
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

    /// |u(n+1) - u(n)|_2 / |u(n+1)|_2 over free faces (after step(): vel = new, adv = old).
    double relative_change() const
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

    bool solve_steady(double tolerance, uint64_t max_steps)
    {
        ensure_built();
        stats.steady_solves += 1;
        stats.steady_steps = 0;
        stats.steady_converged = false;
        double U = 0.0;
        for (const auto& b : bc)
            if (b.kind == BoundaryKind::velocity) U = std::max(U, b.velocity_mps.length());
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

    uint64_t average(uint64_t steps)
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
                parallel_range(int((a.size() + kReduceChunk - 1) / kReduceChunk), grain(), [&](int c0, int c1) {
                    for (size_t i = size_t(c0) * kReduceChunk; i < std::min(a.size(), size_t(c1) * kReduceChunk); ++i)
                        a[i] += v[i];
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

    size_t set_mask(const std::vector<uint8_t>& mask)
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
};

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

size_t FluidSolver::classify_solids(const openvdb::FloatGrid& phi, double hysteresis_m)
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

// ------------------------------------------------------------------------------------------
// FluidWind

namespace {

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
        BoundaryCondition wind{BoundaryKind::velocity, w};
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
    if (phi_dynamic) m_solver.classify_solids(*phi_dynamic);
    m_solver.fill_velocity(params.wind_mps);
    m_solver.project();
    if (phi_dynamic) {
        solve(params.max_steady_steps, params.average_steps);
    } else {
        m_initial_solve_pending = true;  // the first update_solids() brings the scene and solves
    }
}

bool FluidWind::solve(uint64_t max_steps, uint64_t average_steps)
{
    m_solver.stats().averaged_steps = 0;
    if (m_solver.solve_steady(m_params.steady_tolerance, max_steps)) return true;
    // No steady state (an unsteady wake): use the mean flow over a window instead of a snapshot.
    m_solver.average(average_steps);
    return false;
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
    const size_t changed = m_solver.classify_solids(
        phi_dynamic, m_params.classify_hysteresis_voxels * phi_dynamic.voxelSize()[0]);
    m_solver.stats().reclassified_cells += changed;
    m_changed_since_solve += changed;
    if (m_initial_solve_pending) {
        m_initial_solve_pending = false;
        m_changed_since_solve = 0;
        m_solver.project();
        solve(m_params.max_steady_steps, m_params.average_steps);
    } else if (changed && m_changed_since_solve >= std::max<uint64_t>(1, m_params.resolve_min_changed_cells)) {
        m_changed_since_solve = 0;
        m_solver.stats().resolves += 1;
        m_solver.project();
        solve(m_params.resolve_max_steps, m_params.resolve_average_steps);
    } else if (changed) {
        // A few cells: their faces are walls now; keep the flow divergence-free around them.
        m_solver.stats().projections_only += 1;
        m_solver.project();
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
