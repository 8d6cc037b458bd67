#include "flake.h"

#include <algorithm>
#include <cmath>

namespace snowpipe {

double flake_max_dt(const FlakeParams& params, const WindField& wind, double max_distance_m)
{
    const double speed = wind.max_speed() + params.fall_speed_mps;
    return max_distance_m / std::max(speed, 1e-6);
}

void flake_step(FlakeState& state, const WindField& wind, const FlakeParams& params, double dt)
{
    // Kinematic model of the core issue: the flake moves with the air plus its terminal fall.
    state.velocity = wind.velocity(state.position) - openvdb::Vec3d(0.0, 0.0, params.fall_speed_mps);
    state.position += state.velocity * dt;
    state.time += dt;
}

} // namespace snowpipe
