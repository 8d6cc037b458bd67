/// @file drift.cpp
/// @brief Drifting snow on the top-view columns (drift.h): u* from the log law, erosion and
/// deposition of Tominaga-type models, Pomeroy & Gray's equilibrium flux, solved steady and upwind.
#include "drift.h"

#include "detail/columns.h"
#include "levelset.h"

#include <algorithm>
#include <cmath>

namespace snowpipe {

double li_pomeroy_threshold(double temperature_c, double z0_m)
{
    const double u_t10 = 9.43 + 0.18 * temperature_c + 0.0033 * temperature_c * temperature_c;
    return kVonKarman * u_t10 / std::log(10.0 / z0_m);
}

double equilibrium_flux(double u_star, double u_star_t, double air_density_kgm3)
{
    if (!(u_star > u_star_t)) return 0.0;
    return kSaltationCoefficient * air_density_kgm3 * u_star_t * (u_star * u_star - u_star_t * u_star_t) /
           (kGravity * u_star);
}

double saltation_height(double u_star) { return 0.08436 * std::pow(std::max(u_star, 0.0), 1.27); }

double air_density(double temperature_c) { return 101325.0 / (287.05 * (temperature_c + 273.15)); }

namespace {

using detail::column_top;

/// The four faces of a column: neighbour offset; the outward normal is (di, dj).
struct Face { int di, dj; };
constexpr Face kFaces[4] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};

/// The column field one frame's saltation works on.
struct Columns {
    int nx = 0, ny = 0;
    std::vector<float> top, base;      ///< metres; NaN: no surface / no solid under it
    std::vector<double> u_star;        ///< m/s
    std::vector<double> dir_x, dir_y;  ///< unit near-surface wind direction (0 in still air)
    size_t index(int a, int b) const { return size_t(b) * size_t(nx) + size_t(a); }
    bool covered(int a, int b) const
    {
        if (a < 0 || b < 0 || a >= nx || b >= ny) return false;
        const size_t c = index(a, b);
        return !std::isnan(top[c]) && !std::isnan(base[c]);
    }
};

} // namespace

DriftFrame drift_snow(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static, const WindField& wind,
                      const DriftSettings& s, openvdb::MaskGrid& changed)
{
    DriftFrame out;
    if (!s.enabled) return out;
    const double dx = phi_dynamic.voxelSize()[0];
    const openvdb::CoordBBox box = phi_dynamic.evalActiveVoxelBoundingBox();
    if (box.empty()) return out;
    Columns col;
    col.nx = box.dim()[0];
    col.ny = box.dim()[1];
    const size_t n = size_t(col.nx) * size_t(col.ny);
    col.top.resize(n);
    col.base.resize(n);
    col.u_star.assign(n, 0.0);
    col.dir_x.assign(n, 0.0);
    col.dir_y.assign(n, 0.0);
    const int k_lo = box.min()[2] - 1, k_hi = box.max()[2] + 1;
    // The near-surface wind: a cell above the snow, where a fluid's first air cell is resolved; a
    // uniform field stands for the wind at the reference height.
    const double z_s = std::isfinite(wind.cell_size()) ? wind.cell_size() : s.uniform_wind_height_m;
    const double log_law = kVonKarman / std::log(z_s / s.roughness_m);
    bool above_threshold = false;
    double u_min = INFINITY, u_max = 0.0;
    {
        const auto dynamic = phi_dynamic.getConstAccessor();
        const auto solid = phi_static.getConstAccessor();
        for (int b = 0; b < col.ny; ++b)
            for (int a = 0; a < col.nx; ++a) {
                const int i = box.min()[0] + a, j = box.min()[1] + b;
                const size_t c = col.index(a, b);
                col.top[c] = column_top(dynamic, i, j, k_lo, k_hi, dx);
                col.base[c] = column_top(solid, i, j, k_lo, k_hi, dx);
                if (!col.covered(a, b)) continue;
                const openvdb::Vec3d xy = phi_dynamic.transform().indexToWorld(openvdb::Vec3d(i, j, 0.0));
                const openvdb::Vec3d u = wind.velocity(openvdb::Vec3d(xy[0], xy[1], col.top[c] + z_s));
                const double speed = std::hypot(u[0], u[1]);
                col.u_star[c] = log_law * speed;
                if (speed > 1e-12) {
                    col.dir_x[c] = u[0] / speed;
                    col.dir_y[c] = u[1] / speed;
                }
                u_min = std::min(u_min, col.u_star[c]);
                u_max = std::max(u_max, col.u_star[c]);
                above_threshold |= col.u_star[c] > s.threshold_friction_velocity_mps;
            }
    }
    out.u_star_min_mps = std::isfinite(u_min) ? u_min : 0.0;
    out.u_star_max_mps = u_max;
    // Below the threshold nothing moves and nothing is touched: the frame stays byte-identical.
    if (!above_threshold) return out;
    out.active = true;

    const double u_t = s.threshold_friction_velocity_mps, rho_s = s.snow_density_kgm3, dt = s.frame_duration_s;
    const double area = dx * dx;
    // D = q / L with E L = Q: the saturation length of the exchange, metres.
    const double length = kSaltationCoefficient * s.air_density_kgm3 * u_t / (s.erosion_coefficient * rho_s * kGravity);
    const double absorb = area / length;  // kg/s deposited per kg/m/s of flux in a column
    // kg/s per column: the erosion E A, and the most it may lose net over the frame (what lies there).
    std::vector<double> erosion(n, 0.0), held(n, 0.0), boundary_in(n, 0.0), outlet(n, 0.0), q(n, 0.0);
    // transmit[c * 4 + f]: metres of face through which column c's flux leaves by face f (downwind
    // and not into a wall); to_cover: into another covered column, else out across the edge.
    std::vector<double> transmit(n * 4, 0.0);
    std::vector<uint8_t> to_cover(n * 4, 0);
    for (int b = 0; b < col.ny; ++b)
        for (int a = 0; a < col.nx; ++a) {
            if (!col.covered(a, b)) continue;
            const size_t c = col.index(a, b);
            const double us = col.u_star[c];
            if (us > u_t) erosion[c] = s.erosion_coefficient * rho_s * us * (1.0 - u_t * u_t / (us * us)) * area;
            held[c] = std::max(0.0, double(col.top[c]) - double(col.base[c])) * rho_s * area / dt;
            for (int f = 0; f < 4; ++f) {
                const double along = col.dir_x[c] * kFaces[f].di + col.dir_y[c] * kFaces[f].dj;
                const int qa = a + kFaces[f].di, qb = b + kFaces[f].dj;
                const bool neighbour = col.covered(qa, qb);
                if (along < 0.0 && !neighbour) {
                    // Fetch: snow saltates in from beyond the cover at the equilibrium flux.
                    boundary_in[c] += equilibrium_flux(us, u_t, s.air_density_kgm3) * (-along) * dx;
                    continue;
                }
                if (along <= 0.0) continue;
                // A wall: the solid itself rises above this column's snow by more than a voxel
                // (a body's face, not a bump in the snow, which the grains hop over).
                if (neighbour && col.base[col.index(qa, qb)] - col.top[c] > dx) continue;
                transmit[c * 4 + size_t(f)] = along * dx;
                to_cover[c * 4 + size_t(f)] = neighbour ? 1 : 0;
                outlet[c] += along * dx;
            }
        }
    // Steady upwind balance per column, q (outlet + A/L) = inflow + E A, by Gauss-Seidel sweeps
    // in the four raster orders; the deposition term makes each sweep a contraction. Where that
    // would take more than the column holds (net loss inflow - q outlet beyond `held`), the column
    // erodes only down to its solid: q outlet = inflow + held, and E becomes what that takes. Gross
    // erosion itself is not capped: over snow in equilibrium it is redeposited in place.
    std::vector<double> taken(erosion);
    const auto inflow = [&](int a, int b) {
        double in = boundary_in[col.index(a, b)];
        for (int f = 0; f < 4; ++f) {
            const int qa = a + kFaces[f].di, qb = b + kFaces[f].dj;
            if (!col.covered(qa, qb)) continue;
            const size_t d = col.index(qa, qb);
            in += q[d] * transmit[d * 4 + size_t(f ^ 1)];  // the donor's face towards (a, b)
        }
        return in;
    };
    constexpr int kMaxIterations = 400;
    for (int it = 0; it < kMaxIterations; ++it) {
        double change = 0.0, largest = 0.0;
        for (int order = 0; order < 4; ++order) {
            const bool flip_a = order & 1, flip_b = order & 2;
            for (int bb = 0; bb < col.ny; ++bb)
                for (int aa = 0; aa < col.nx; ++aa) {
                    const int a = flip_a ? col.nx - 1 - aa : aa, b = flip_b ? col.ny - 1 - bb : bb;
                    if (!col.covered(a, b)) continue;
                    const size_t c = col.index(a, b);
                    const double in = inflow(a, b);
                    double next = (in + erosion[c]) / (outlet[c] + absorb);
                    taken[c] = erosion[c];
                    if (in - next * outlet[c] < -held[c] && outlet[c] > 0.0) {
                        next = (in + held[c]) / outlet[c];
                        taken[c] = next * (outlet[c] + absorb) - in;
                    }
                    change = std::max(change, std::abs(next - q[c]));
                    largest = std::max(largest, next);
                    q[c] = next;
                }
        }
        out.iterations = it + 1;
        if (!(change > 1e-13 * largest)) break;
    }

    // The books, from one flux per face so that what leaves a column is exactly what the next
    // receives: the surface gains inflow - outflow, i.e. D A = inflow + E A - outflow.
    std::vector<double> gain(n, 0.0);
    double eroded = 0.0, deposited = 0.0, in_total = 0.0, out_total = 0.0;
    for (int b = 0; b < col.ny; ++b)
        for (int a = 0; a < col.nx; ++a) {
            if (!col.covered(a, b)) continue;
            const size_t c = col.index(a, b);
            gain[c] += boundary_in[c];
            in_total += boundary_in[c];
            for (int f = 0; f < 4; ++f) {
                const double flux = q[c] * transmit[c * 4 + size_t(f)];
                if (flux == 0.0) continue;
                gain[c] -= flux;
                if (to_cover[c * 4 + size_t(f)]) gain[col.index(a + kFaces[f].di, b + kFaces[f].dj)] += flux;
                else out_total += flux;
            }
        }
    for (size_t c = 0; c < n; ++c) {
        eroded += taken[c];
        deposited += gain[c] + taken[c];
    }
    const double to_m3 = dt / rho_s;
    out.eroded_m3 = eroded * to_m3;
    out.deposited_m3 = deposited * to_m3;
    out.inflow_m3 = in_total * to_m3;
    out.outflow_m3 = out_total * to_m3;

    out.i0 = box.min()[0];
    out.j0 = box.min()[1];
    out.nx = col.nx;
    out.ny = col.ny;
    out.depth_change_m.assign(n, detail::kNoTop);
    out.friction_velocity_mps.assign(n, detail::kNoTop);
    const float band = phi_dynamic.background();
    auto acc = phi_dynamic.getAccessor();
    const auto solid = phi_static.getConstAccessor();
    auto mask = changed.getAccessor();
    double gained = 0.0;
    for (int b = 0; b < col.ny; ++b)
        for (int a = 0; a < col.nx; ++a) {
            if (!col.covered(a, b)) continue;
            const size_t c = col.index(a, b);
            const double change = gain[c] * to_m3 / area;  // metres of snow
            out.depth_change_m[c] = static_cast<float>(change);
            out.friction_velocity_mps[c] = static_cast<float>(col.u_star[c]);
            // Never below the solid: the net loss is capped by the snow there, this guards rounding.
            const float new_top = std::max(col.base[c], static_cast<float>(col.top[c] + change));
            if (new_top == col.top[c]) continue;
            gained += detail::move_column_top(acc, solid, mask, box.min()[0] + a, box.min()[1] + b, col.top[c],
                                              new_top, col.base[c], band, dx);
        }
    out.applied_m3 = gained * dx * dx * dx;
    return out;
}

} // namespace snowpipe
