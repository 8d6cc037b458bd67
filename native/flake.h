/// @file flake.h
/// @brief Snowflake (wind package) motion: one explicit Euler step through a wind field (paper 4.2).
///
/// Sim frame: metres, Z up, gravity along -Z. The wind issue refines this model (quadratic drag
/// toward the air velocity, MMAL05 flutter); the signatures stay.
#pragma once

#include "wind.h"
#include <cstdint>

namespace snowpipe {

struct FlakeParams {
    double fall_speed_mps = 1.0;   ///< terminal fall speed in still air, m/s
    double gravity_mps2 = 9.81;
    double flutter_amplitude_m = 0.0; ///< radius of the MMAL05 lift circle; 0 disables flutter
};

struct FlakeState {
    openvdb::Vec3d position{0.0};  ///< metres
    openvdb::Vec3d velocity{0.0};  ///< m/s
    double flutter_phase = 0.0;    ///< radians, seeded per package
    double flutter_frequency = 0.0;///< Hz, seeded per package
    double time = 0.0;             ///< seconds since emission
};

/// The largest stable Euler step (seconds) for @a params in @a wind, so a package never moves
/// more than @a max_distance_m in one step.
double flake_max_dt(const FlakeParams& params, const WindField& wind, double max_distance_m);

/// Advance @a state by @a dt seconds (explicit Euler).
void flake_step(FlakeState& state, const WindField& wind, const FlakeParams& params, double dt);

} // namespace snowpipe
