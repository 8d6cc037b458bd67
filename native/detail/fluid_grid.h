/// @file detail/fluid_grid.h
/// @brief The grid plumbing of the fluid solver: deterministic parallel loops and reductions, and
/// the MAC face-velocity storage with its trilinear sampler.
///
/// Internal to native/fluid*.cpp; header-only so the hot sampler stays inlinable.
#pragma once

#include <openvdb/openvdb.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <array>
#include <cstddef>
#include <vector>

namespace snowpipe::detail {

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

inline constexpr size_t kReduceChunk = 4096;

/// Calls f(begin, end) over [0, n) in whole chunks of kReduceChunk items, @a grain chunks or more
/// a task (grain <= 0: one serial call).
template <class F>
void parallel_chunks(size_t n, int grain, const F& f)
{
    parallel_range(int((n + kReduceChunk - 1) / kReduceChunk), grain, [&](int c0, int c1) {
        f(size_t(c0) * kReduceChunk, std::min(n, size_t(c1) * kReduceChunk));
    });
}

/// f(begin, end) for each fixed chunk of [0, n), in chunk order: the chunks, not the threads,
/// decide the partial results, so reductions over them are thread-count independent.
template <class F>
std::vector<double> chunk_partials(size_t n, int grain, const F& f)
{
    std::vector<double> partial((n + kReduceChunk - 1) / kReduceChunk, 0.0);
    // Down to one chunk a task: each chunk is a whole reduction's worth of work.
    parallel_chunks(n, std::min(grain, 1), [&](size_t b, size_t e) {
        for (size_t s = b; s < e; s += kReduceChunk)
            partial[s / kReduceChunk] = f(s, std::min(e, s + kReduceChunk));
    });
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
__attribute__((always_inline)) inline double sample_field(const FaceField& f, const openvdb::Vec3d& q,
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

} // namespace snowpipe::detail
