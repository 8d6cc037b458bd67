/// @file flake.cpp
/// @brief Quadratic-drag snowflake motion with MMAL05-style flutter (paper 4.2).
#include "flake.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace snowpipe {

namespace {

constexpr double kTwoPi = 6.283185307179586476925286766559;

uint64_t splitmix64(uint64_t& x)
{
    uint64_t z = (x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

double unit_double(uint64_t& x) { return double(splitmix64(x) >> 11) * (1.0 / 9007199254740992.0); }

double flutter_speed(const FlakeParams& p)
{
    if (!(p.flutter_amplitude_m > 0.0)) return 0.0;
    const double f = std::max({p.flutter_frequency_min_hz, p.flutter_frequency_max_hz, 0.0});
    return p.flutter_amplitude_m * kTwoPi * f;
}

} // namespace

double flake_max_dt(const FlakeParams& params, const WindField& wind, double max_distance_m)
{
    const double vt = std::max(params.fall_speed_mps, 0.0);
    const double air = wind.max_speed();
    const double speed = std::max(air + vt + flutter_speed(params), 1e-6);
    double dt = std::numeric_limits<double>::infinity();
    const double h = wind.cell_size();
    if (std::isfinite(h)) dt = std::min(dt, params.cfl * h / speed);
    if (max_distance_m > 0.0) dt = std::min(dt, max_distance_m / speed);
    if (vt > 0.0) {
        const double k = params.gravity_mps2 / (vt * vt);
        dt = std::min(dt, 0.5 / (k * std::max(air + vt, 1e-6)));
    }
    return dt;
}

void flake_step(FlakeState& state, const WindField& wind, const FlakeParams& params, double dt)
{
    const openvdb::Vec3d air = wind.velocity(state.position);
    openvdb::Vec3d flutter(0.0);
    if (params.flutter_amplitude_m > 0.0 && state.flutter_frequency > 0.0) {
        const double w = kTwoPi * state.flutter_frequency;
        const double th = w * state.time + state.flutter_phase;
        flutter = openvdb::Vec3d(-std::sin(th), std::cos(th), 0.0) * (params.flutter_amplitude_m * w);
    }
    const double vt = params.fall_speed_mps;
    if (!(vt > 0.0)) {
        state.velocity = air;
        state.position += (air + flutter) * dt;
        state.time += dt;
        return;
    }
    const double k = params.gravity_mps2 / (vt * vt);
    const openvdb::Vec3d rel = air - state.velocity;
    const openvdb::Vec3d acc = openvdb::Vec3d(0.0, 0.0, -params.gravity_mps2) + rel * (k * rel.length());
    state.position += (state.velocity + flutter) * dt;
    state.velocity += acc * dt;
    state.time += dt;
}

void flake_seed(FlakeState& state, uint64_t seed, const FlakeParams& params)
{
    uint64_t x = seed;
    state.flutter_phase = kTwoPi * unit_double(x);
    const double lo = params.flutter_frequency_min_hz, hi = params.flutter_frequency_max_hz;
    state.flutter_frequency = lo + (hi - lo) * unit_double(x);
}

} // namespace snowpipe
