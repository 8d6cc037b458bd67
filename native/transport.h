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
    double volume_m3 = 0.0;       ///< the snow it carries (its radius is r_wp whatever it carries)
    FlakeState flake;             ///< position (metres) and velocity (m/s)
    uint64_t rng_state = 0;       ///< per-package stream (splitmix64), so order never matters
    uint32_t steps = 0;           ///< steps taken so far; bounded by TraceSettings::max_steps
    uint8_t has_deposited = 0;    ///< some of its snow (or its lineage's) is in the snow already
    uint16_t glide_steps = 0;     ///< steps to slide before it may settle (a full site's remainder)
};

/// splitmix64 step; the package random streams (emission offsets, flutter).
uint64_t splitmix64(uint64_t& state);
double uniform01(uint64_t& state);

/// Horizontal emission rectangle at height z (paper 4.2: "a parameterized patch above the scene").
struct EmissionPatch {
    openvdb::Vec2d lo, hi;  ///< metres
    double z = 0.0;         ///< metres
    double area() const { return (hi[0] - lo[0]) * (hi[1] - lo[1]); }
};

/// @a count wind packages carrying @a volume_m3 each over @a patch, ids first_id ..
/// first_id + count - 1. Positions follow the R2 low-discrepancy sequence (Roberts 2018, the
/// additive recurrence of the plastic number) shifted by a seeded offset: any run of consecutive
/// ids, a frame's or a buffer's, covers the patch evenly, where independent uniform points would
/// leave clumps and gaps as deep as a few packages. Each id's position depends only on (seed, id).
/// A package leaves at its terminal velocity, @a wind's there plus @a fall_speed_mps downward:
/// snow reaches it long before it falls into the scene, and a package released from rest in a
/// strong wind would land further downwind than the emission patch's drift allows for.
std::vector<SnowPackage> emit_wind_packages(const EmissionPatch& patch, uint64_t first_id,
                                            size_t count, double volume_m3, uint64_t seed,
                                            const WindField& wind, double fall_speed_mps);

struct TraceSettings {
    const SnowDeposition* deposition = nullptr;  ///< stability and the site search (paper 4.1, 4.4)
    double package_radius_m = 0.05;      ///< r_wp: the collision radius (paper 4.3)
    FlakeParams flake;
    openvdb::Vec3d domain_lo, domain_hi; ///< a package leaving this box can hit nothing: lost
    uint32_t max_steps = 20000;          ///< total steps before a package counts as stuck (lost)
    uint32_t steps_per_trace = 4000;     ///< steps per trace call before it returns in flight
};

/// lost: left the domain, so it can hit nothing; stuck: used up its steps without settling.
enum class TraceOutcome : uint8_t { stable = 0, lost = 1, in_flight = 2, stuck = 3 };

struct TraceResult {
    TraceOutcome outcome = TraceOutcome::in_flight;
    DepositSite site;                    ///< for a stable outcome, against the traced phi_dynamic
};

/// Trace @a package (updated in place) through @a wind and over the surface of @a phi_dynamic
/// until it reaches a stable point, is lost, or uses up steps_per_trace. A wind package collides
/// where phi_dynamic <= r_wp (4.3) and becomes a slide package at its closest point (4.2). A slide
/// package deposits at a stable site; on an unstable surface it slides along gravity projected
/// onto the tangent plane, and where the surface turns away beneath it (an overhang, a wall
/// steeper than kDetachAngle, an edge) it falls from there as a flake. Snow on a level surface
/// that may not keep it (snowpipe:receive = false) has nowhere to go and is lost.
TraceResult trace_package(SnowPackage& package, const LevelSetSampler& phi_dynamic,
                          const WindField& wind, const ReceiveTest& can_receive,
                          const TraceSettings& settings);

} // namespace snowpipe
