/// @file transport.h
/// @brief Snow packages (paper 4.2, 4.3): wind packages emitted above the scene and advected by
/// the wind field, and slide packages traced over the phi_dynamic surface to stable points.
///
/// Sim frame throughout: metres, Z up, gravity along -Z. Tracing a package reads the level sets
/// only, so packages trace in parallel against a frozen phi_dynamic and the result depends on
/// nothing but the package's own state (deterministic for any thread count).
#pragma once

#include "deposit.h"
#include "flake.h"
#include "levelset.h"
#include "wind.h"

#include <cstdint>
#include <functional>
#include <vector>

namespace snowpipe {

enum class PackageKind : uint8_t { wind_package = 0, slide_package = 1 };

struct SnowPackage {
    uint64_t id = 0;              ///< emission order; remainder packages get fresh ids
    PackageKind kind = PackageKind::wind_package;
    double volume_m3 = 0.0;       ///< the snow it carries; the radius follows from it
    FlakeState flake;             ///< position (metres) and velocity (m/s)
    uint64_t rng_state = 0;       ///< per-package stream (splitmix64), so order never matters
    uint32_t steps = 0;           ///< steps taken so far; bounded by TraceSettings::max_steps
    uint8_t must_move = 0;        ///< its last stable point was taken by another deposit: move on
    double radius() const;        ///< sphere radius for volume_m3
};

/// Sphere volume for radius @a r (metres).
double package_volume(double r);

/// splitmix64 step; the package random streams (emission positions, flutter, random walk).
uint64_t splitmix64(uint64_t& state);
double uniform01(uint64_t& state);

/// Horizontal emission rectangle at height z (paper 4.2: "a parameterized patch above the scene").
struct EmissionPatch {
    openvdb::Vec2d lo, hi;  ///< metres
    double z = 0.0;         ///< metres
    double area() const { return (hi[0] - lo[0]) * (hi[1] - lo[1]); }
};

/// @a count wind packages of radius @a radius_m at seeded random points of @a patch, ids
/// first_id .. first_id + count - 1. Each id's position depends only on (seed, id).
std::vector<SnowPackage> emit_wind_packages(const EmissionPatch& patch, uint64_t first_id,
                                            size_t count, double radius_m, uint64_t seed);

struct TraceSettings {
    double angle_of_repose_deg = 0.0;
    double alpha = 0.8;                  ///< shape function smoothing (paper 4.5)
    FlakeParams flake;
    openvdb::Vec3d domain_lo, domain_hi; ///< a package leaving this box can hit nothing: lost
    uint32_t max_steps = 20000;          ///< total steps before a package counts as stuck (lost)
    uint32_t steps_per_trace = 4000;     ///< steps per trace call before it returns in flight
};

/// lost: left the domain, so it can hit nothing; stuck: used up its steps without settling.
enum class TraceOutcome : uint8_t { stable = 0, lost = 1, in_flight = 2, stuck = 3 };

struct TraceResult {
    TraceOutcome outcome = TraceOutcome::in_flight;
    openvdb::Vec3d surface_point{0.0};   ///< x_s, for a stable outcome
    openvdb::Vec3d normal{0.0};          ///< unit normal at x_s
    openvdb::Vec3d deposit_center{0.0};  ///< x_i, accepted against the traced phi_dynamic
};

/// Whether surface point x_s may keep snow (art direction: snowpipe:receive = false blocks it).
using ReceiveTest = std::function<bool(const openvdb::Vec3d&)>;

/// Is the surface at normal @a n stable: theta (normal to horizontal plane) >= theta_AOR (4.1)?
double surface_angle_deg(const openvdb::Vec3d& n);

/// Trace @a package (updated in place) through @a wind and over the surface of @a phi_dynamic
/// until it reaches a stable point, is lost, or uses up steps_per_trace.
TraceResult trace_package(SnowPackage& package, const LevelSetSampler& phi_dynamic,
                          const WindField& wind, const ReceiveTest& can_receive,
                          const TraceSettings& settings);

/// Where a slide package of radius @a r at surface point @a x_s (unit normal @a n) deposits: the
/// surface there is stable (4.1), may keep snow, and a site is found (4.4) whose shape reaches
/// past x_s (site_raises_surface); otherwise the site is not accepted. The trace and the flush
/// (re-examining a site an earlier propagation changed) both call it, so that they accept the
/// same sites.
DepositSite stable_deposit_site(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s,
                                const openvdb::Vec3d& n, const ReceiveTest& can_receive,
                                double angle_of_repose_deg, double r, double alpha);

} // namespace snowpipe
