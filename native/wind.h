/// @file wind.h
/// @brief The wind-field interface that wind packages are advected through (paper 4, 4.2).
///
/// Every position and velocity here is in the simulation frame: metres, right-handed, Z up,
/// gravity along -Z. Implementations must be safe to call concurrently from many TBB threads
/// (const methods only, no hidden caches) so that package tracing stays deterministic.
#pragma once

#include <openvdb/openvdb.h>
#include <functional>
#include <memory>

namespace snowpipe {

class WindField {
public:
    virtual ~WindField() = default;
    /// Air velocity at @a position_m (metres, sim frame), in m/s.
    virtual openvdb::Vec3d velocity(const openvdb::Vec3d& position_m) const = 0;
    /// The undisturbed (far-field, inflow) wind in m/s. Fields that fall back to the global wind
    /// outside their domain, as the paper's fluid does, get this default for free.
    virtual openvdb::Vec3d global_velocity() const { return velocity(openvdb::Vec3d(1e30)); }
    /// An upper bound of |velocity| anywhere, in m/s; bounds the Euler step (CFL).
    virtual double max_speed() const = 0;
    /// The cell size the field varies on, in metres (infinity for a uniform field); bounds the step.
    virtual double cell_size() const = 0;
    /// Called at the end of each frame that changed phi_dynamic (sim frame, metres), and on
    /// restore. A fluid field re-classifies its solid cells and re-solves when enough changed
    /// (paper 4: "recomputed whenever a change in internal fluid cell classification occurs").
    /// Returns the number of cells whose classification changed. Not called concurrently.
    virtual size_t update_solids(const openvdb::FloatGrid& /*phi_dynamic*/) { return 0; }
    /// Cancellation for long solves (true = stop): polled by a fluid between its steps. A solve
    /// it stopped is incomplete, so its caller must not go on with the field.
    virtual void set_interrupter(std::function<bool()> /*interrupter*/) {}
};

/// mode "none" and "constant": the same velocity everywhere ("none" is the zero vector).
class ConstantWind final : public WindField {
public:
    explicit ConstantWind(const openvdb::Vec3d& velocity_mps) : m_velocity(velocity_mps) {}
    openvdb::Vec3d velocity(const openvdb::Vec3d&) const override { return m_velocity; }
    double max_speed() const override { return m_velocity.length(); }
    double cell_size() const override { return std::numeric_limits<double>::infinity(); }
private:
    openvdb::Vec3d m_velocity;
};

using WindFieldPtr = std::shared_ptr<WindField>;

} // namespace snowpipe
