/// @file flake.h
/// @brief Snowflake (wind package) motion: one explicit Euler step through a wind field (paper 4.2).
///
/// A simplified [MMAL05] snowflake, rotation ignored: gravity plus quadratic drag toward the local
/// air velocity,
///     dv/dt = g + k |u_air - v| (u_air - v),   k = |g| / v_t^2,
/// so a flake released from rest in still air falls at v_t tanh(|g| t / v_t) and in a uniform
/// wind its horizontal velocity relaxes to the wind's. Flutter (the MMAL05 lift) is a small
/// horizontal circle of radius flutter_amplitude_m traced at the flake's own seeded frequency and
/// phase; it is added to the position update only, so it never feeds back into the drag.
///
/// Sim frame: metres, Z up, gravity along -Z. Time in seconds, velocities in m/s.
#pragma once

#include "wind.h"
#include <cstdint>

namespace snowpipe {

struct FlakeParams {
    double fall_speed_mps = 1.0;   ///< terminal fall speed v_t in still air, m/s (snow.fall_speed_mps)
    double gravity_mps2 = 9.81;
    double flutter_amplitude_m = 0.0; ///< radius of the MMAL05 lift circle; 0 disables flutter
    double flutter_frequency_min_hz = 0.5; ///< range the per-flake frequency is drawn from (flake_seed)
    double flutter_frequency_max_hz = 1.5;
    double cfl = 1.0;              ///< flake_max_dt: at most this many wind cells per step
};

struct FlakeState {
    openvdb::Vec3d position{0.0};  ///< metres
    openvdb::Vec3d velocity{0.0};  ///< m/s (the drag-governed velocity, without flutter)
    double flutter_phase = 0.0;    ///< radians, seeded per package
    double flutter_frequency = 0.0;///< Hz, seeded per package
    double time = 0.0;             ///< seconds since emission
};

/// The largest stable Euler step (seconds) for @a params in @a wind: the minimum of
/// cfl * wind.cell_size() / speed, @a max_distance_m / speed (so a package never moves more than
/// max_distance_m, e.g. its radius, in one step) and 0.5 / (k (wind.max_speed() + v_t)) (the
/// explicit drag stays stable), where speed = wind.max_speed() + v_t + the flutter speed.
double flake_max_dt(const FlakeParams& params, const WindField& wind, double max_distance_m);

/// Advance @a state by @a dt seconds (explicit Euler). A non-positive fall speed makes the flake
/// massless: it moves with the air. Thread-safe for distinct states.
void flake_step(FlakeState& state, const WindField& wind, const FlakeParams& params, double dt);

/// Seed the flutter of @a state from @a seed: phase uniform in [0, 2 pi), frequency uniform in
/// [flutter_frequency_min_hz, flutter_frequency_max_hz]. Deterministic (splitmix64), so a package's
/// path depends only on its seed, never on thread scheduling.
void flake_seed(FlakeState& state, uint64_t seed, const FlakeParams& params);

} // namespace snowpipe
