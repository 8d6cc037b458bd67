#include "repose.h"

#include "levelset.h"
#include "detail/columns.h"

#include <cmath>
#include <limits>

namespace snowpipe {

namespace {

using detail::column_top;
using detail::kNoTop;
constexpr int kMaxSweeps = 24;

/// The 16-neighbourhood of a column: a chamfer metric within 1.4% of the Euclidean distance,
/// so the envelope's slope limit holds to a fraction of a degree in every direction.
struct Offset { int di, dj; double length; };
const Offset kNeighbours[] = {
    {-1, 0, 1.0}, {0, -1, 1.0}, {-1, -1, M_SQRT2}, {1, -1, M_SQRT2},
    {-2, -1, std::sqrt(5.0)}, {-1, -2, std::sqrt(5.0)}, {1, -2, std::sqrt(5.0)}, {2, -1, std::sqrt(5.0)},
};  // the half that a forward raster sweep has visited; a backward sweep uses their negatives

} // namespace

SlidSnow limit_to_angle_of_repose(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static,
                                  double angle_of_repose_deg, double tolerance_m, openvdb::MaskGrid& changed)
{
    SlidSnow out;
    const double dx = phi_dynamic.voxelSize()[0];
    openvdb::CoordBBox box = phi_dynamic.evalActiveVoxelBoundingBox();
    if (box.empty() || angle_of_repose_deg <= 0.0) return out;  // at theta_AOR 0 any slope holds
    const int nx = box.dim()[0], ny = box.dim()[1];
    const int k_lo = box.min()[2] - 1, k_hi = box.max()[2] + 1;
    const auto index = [&](int a, int b) { return size_t(b) * size_t(nx) + size_t(a); };

    std::vector<float> top(size_t(nx) * ny), base(size_t(nx) * ny);
    {
        const auto dynamic = phi_dynamic.getConstAccessor();
        const auto solid = phi_static.getConstAccessor();
        for (int b = 0; b < ny; ++b)
            for (int a = 0; a < nx; ++a) {
                const int i = box.min()[0] + a, j = box.min()[1] + b;
                top[index(a, b)] = column_top(dynamic, i, j, k_lo, k_hi, dx);
                base[index(a, b)] = column_top(solid, i, j, k_lo, k_hi, dx);
            }
    }
    // The envelope E = max(base, min(top, min_q E(q) + rise * |p - q|)), swept to convergence:
    // the highest surface under the snow whose slope nowhere exceeds rise per metre.
    const double rise = dx / std::tan(angle_of_repose_deg * M_PI / 180.0);  // per voxel step
    std::vector<float> envelope(top);
    const auto relax = [&](int a, int b, int sign) {
        float& e = envelope[index(a, b)];
        const float floor_z = base[index(a, b)];
        if (std::isnan(e) || std::isnan(floor_z) || e <= floor_z) return false;
        float limit = e;
        for (const Offset& o : kNeighbours) {
            const int qa = a + sign * o.di, qb = b + sign * o.dj;
            if (qa < 0 || qb < 0 || qa >= nx || qb >= ny) {
                limit = std::min(limit, static_cast<float>(floor_z + rise * o.length));
                continue;
            }
            // A neighbour with no surface under it is a drop-off: the snow must come down to the
            // solid's own top at the edge.
            const float q = envelope[index(qa, qb)];
            const float from = std::isnan(q) ? floor_z : q;
            limit = std::min(limit, static_cast<float>(from + rise * o.length));
        }
        limit = std::max(limit, floor_z);
        if (limit < e) { e = limit; return true; }
        return false;
    };
    for (int sweep = 0; sweep < kMaxSweeps; ++sweep) {
        bool moved = false;
        for (int b = 0; b < ny; ++b)
            for (int a = 0; a < nx; ++a) moved |= relax(a, b, +1);
        for (int b = ny - 1; b >= 0; --b)
            for (int a = nx - 1; a >= 0; --a) moved |= relax(a, b, -1);
        if (!moved) break;
    }

    // Lower each column whose top came down: every band voxel of it now measures its distance to
    // the new top, vertically (an upper bound; renormalization makes it exact), and never lies
    // outside the solid's own surface.
    const float band = phi_dynamic.background();
    auto acc = phi_dynamic.getAccessor();
    const auto solid = phi_static.getConstAccessor();
    auto mask = changed.getAccessor();
    for (int b = 0; b < ny; ++b) {
        for (int a = 0; a < nx; ++a) {
            const float old_top = top[index(a, b)], new_top = envelope[index(a, b)];
            if (std::isnan(old_top) || !(old_top - new_top > tolerance_m)) continue;
            const int i = box.min()[0] + a, j = box.min()[1] + b;
            const double removed = -detail::move_column_top(acc, solid, mask, i, j, old_top, new_top, base[index(a, b)],
                                                             band, dx);
            if (removed <= 0.0) continue;
            // Down the stable surface to where it levels off: the snow keeps sliding while each
            // step still drops by more than half what the limit allows.
            int ca = a, cb = b;
            bool off = false;
            for (int step = 0; step < 4 * (nx + ny) && !off; ++step) {
                int best_a = ca, best_b = cb;
                float lowest = envelope[index(ca, cb)] - static_cast<float>(0.5 * rise);
                for (int di = -1; di <= 1 && !off; ++di)
                    for (int dj = -1; dj <= 1; ++dj) {
                        if (!di && !dj) continue;
                        const int qa = ca + di, qb = cb + dj;
                        const bool inside = qa >= 0 && qb >= 0 && qa < nx && qb < ny;
                        const float q = inside ? envelope[index(qa, qb)] : kNoTop;
                        if (std::isnan(q)) { off = true; best_a = qa; best_b = qb; break; }
                        if (q < lowest) { lowest = q; best_a = qa; best_b = qb; }
                    }
                if (best_a == ca && best_b == cb) break;
                ca = best_a;
                cb = best_b;
            }
            const float rest_z = off ? new_top : envelope[index(ca, cb)];
            out.destinations.push_back(phi_dynamic.transform().indexToWorld(
                openvdb::Vec3d(box.min()[0] + ca, box.min()[1] + cb, rest_z / dx)));
            out.fell_off.push_back(off ? 1 : 0);
            out.volumes_m3.push_back(removed * dx * dx * dx);
            out.total_m3 += removed * dx * dx * dx;
        }
    }
    return out;
}

} // namespace snowpipe
