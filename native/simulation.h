/// @file simulation.h
/// @brief A shot's snow buildup: the dual level sets, the packages in flight and the accounting,
/// advanced one frame (one snapshot of the buildup, paper 1) at a time.
#pragma once

#include "deposit.h"
#include "drift.h"
#include "levelset.h"
#include "scan_convert.h"
#include "transport.h"
#include "wind.h"

#include <deque>
#include <functional>
#include <stdexcept>
#include <vector>

namespace snowpipe {

struct SimulationSettings {
    double voxel_size_m = 0.01;
    double package_radius_m = 0.05;   ///< r_wp
    double temperature_c = -5.0;
    double alpha = 0.8;
    double snowfall_depth_m = 0.25;   ///< fresh depth on open flat ground by the last frame
    int propagation_buffer = 4096;
    uint64_t seed = 1;
    int frame_count = 1;
    double fall_speed_mps = 1.0;
    bool localized_renormalization = true;
    /// Peak height h of one package's deposit on level ground, in voxels (snow.deposit_height_voxels):
    /// a package carries V_s(h) = pi r_wp^2 C_alpha h (paper 4.5), a thin layer, not a sphere. Lower
    /// where a frame's snowfall would otherwise be covered by fewer than four deposits.
    double deposit_height_voxels = 1.0;
    /// A remainder is "significant" (paper 4.4) from this fraction of a package's volume; smaller
    /// ones cannot be resolved and are counted as lost (unresolved).
    double min_remainder_fraction = 0.01;
    /// Curvature-flow steps of settle_snow at the end of each frame (0: none).
    int settle_iterations = 2;
    /// Rounds of limit_to_angle_of_repose per frame, each followed by the packages it sheds.
    int repose_rounds = 3;
    /// Half thickness given to open sheets, in voxels: thick enough that central differences
    /// of phi never straddle both faces of the sheet.
    double sheet_half_thickness_voxels = 1.5;
    /// Drifting snow after each frame's packages have landed (drift.h); off by default.
    DriftSettings drift{};
};

/// Running totals; volumes in m^3, kept in double so emitted = deposited + in flight + lost holds.
struct Accounting {
    uint64_t packages_emitted = 0;
    uint64_t packages_deposited = 0;  ///< packages some of whose snow (their lineage's) stayed
    uint64_t packages_lost = 0;       ///< packages none of whose snow stayed: escaped, blocked or stuck
    uint64_t packages_stuck = 0;      ///< part of packages_lost: used up their steps
    uint64_t packages_slid = 0;       ///< slide packages made of snow the angle of repose shed
    uint64_t propagations = 0;
    uint64_t flushes = 0;
    double volume_emitted = 0.0;
    double volume_deposited = 0.0;
    double volume_lost = 0.0;         ///< escaped + blocked + stuck + unresolved remainders
    double volume_slid = 0.0;         ///< snow taken off slopes steeper than theta_AOR and moved on
    double volume_unresolved = 0.0;   ///< part of volume_lost: remainders too small to place, or
                                      ///< left at a full site with no downhill to move on to
    /// What drifting snow added to the grid (negative: took away), by inside_volume; it is part of
    /// volume_deposited, so emitted + drifted = deposited + lost + in flight.
    double volume_drifted = 0.0;
};

struct FrameTimings {
    double trace_s = 0.0, deposit_s = 0.0, renormalize_s = 0.0, wind_s = 0.0, drift_s = 0.0;
};

/// What a shot emits (paper 4.2), known before anything is scanned: the emission patch at the
/// first frame's height, the level sets' half-width, the snow one package carries and the
/// shot's package count. SnowSimulation uses exactly this; the resource estimate reads it too.
struct EmissionPlan {
    EmissionPatch patch;          ///< metres, sim frame
    int half_width_voxels = 0;    ///< narrow_band_half_width(r_wp, voxel)
    double package_volume_m3 = 0.0;
    uint64_t total_packages = 0;  ///< over all frames
};

/// The emission patch over @a bounds_m (the scene's bound, metres, sim frame) at height
/// @a z_emit: the footprint grown by max(2 r_wp, 5 % of the larger horizontal extent) on each
/// side, shifted upwind by the drift of the far-field wind @a wind_mps (m/s) over the fall to
/// @a landing_top_z (the top the packages land on, snow included; at least the bound's top) and
/// stretched by the drift over the bound's height below that, so that every surface from there
/// down to the bound's bottom gets the footprint's full share of snowfall. Its area depends on
/// neither @a z_emit nor @a landing_top_z.
EmissionPatch emission_patch(const SimulationSettings& settings, const openvdb::BBoxd& bounds_m,
                             const openvdb::Vec3d& wind_mps, double z_emit, double landing_top_z);

/// The plan SnowSimulation's constructor follows for @a settings over @a bounds_m (metres, sim
/// frame) in the far-field wind @a wind_mps (m/s). @throw std::invalid_argument for bad settings.
EmissionPlan plan_emission(const SimulationSettings& settings, const openvdb::BBoxd& bounds_m,
                           const openvdb::Vec3d& wind_mps);

/// Thrown out of simulate_frame when the interrupter asked to stop: the frame is abandoned and
/// the simulation's state is not to be used again (restore a checkpoint instead).
struct SimulationInterrupted : std::runtime_error {
    SimulationInterrupted() : std::runtime_error("the frame was interrupted") {}
};

class SnowSimulation {
public:
    /// @param points_m    scene vertices, metres, sim frame
    /// @param triangles   vertex indices
    /// @param receive     per triangle: may it keep snow (snowpipe:receive)
    /// @param wind        the wind field (ConstantWind, or the fluid)
    /// @throw std::invalid_argument on empty or inconsistent input
    SnowSimulation(const SimulationSettings& settings, const std::vector<openvdb::Vec3d>& points_m,
                   const std::vector<openvdb::Vec3I>& triangles, const std::vector<uint8_t>& receive,
                   WindFieldPtr wind);

    /// Emit this frame's share of the packages and trace them to completion.
    /// @throw SimulationInterrupted when the interrupter fires (polled between flushes, every 256
    /// propagations and by the wind's solves), within a fraction of a second.
    FrameTimings simulate_frame();
    /// Optional cancellation check (true = stop), called on the thread that runs simulate_frame;
    /// the wind gets it too. Empty: never stop.
    void set_interrupter(std::function<bool()> interrupter);

    int frames_done() const { return m_frame; }
    /// Seconds the constructor spent in the wind's first update_solids (a fluid's initial solve).
    double initial_wind_s() const { return m_initial_wind_s; }
    const Accounting& accounting() const { return m_accounting; }
    /// The last frame's drifting snow (inactive when drift is off or the wind stayed below u*t).
    const DriftFrame& last_drift() const { return m_last_drift; }
    double volume_in_flight() const;
    uint64_t packages_in_flight() const { return m_queue.size(); }
    size_t packages_for_frame(int frame_index) const;
    const EmissionPatch& emission_patch() const { return m_patch; }

    const openvdb::FloatGrid& phi_static() const { return *m_phi_static; }
    const openvdb::FloatGrid& phi_dynamic() const { return *m_phi_dynamic; }
    /// The snow layer (snow_level_set); @a cover_thickness_voxels > 0 for a mesh of thin snow;
    /// @a half_width_voxels > 0 narrows its band below the sim's (a published grid's band). With
    /// @a phi_dynamic (a copy taken when a frame ended) the layer of that grid instead of the live
    /// one: it reads nothing that simulate_frame changes, so another thread may call it meanwhile.
    openvdb::FloatGrid::Ptr phi_snow(double cover_thickness_voxels = 0.0, int half_width_voxels = 0,
                                     const openvdb::FloatGrid* phi_dynamic = nullptr) const;
    /// Measured snow volume, m^3: what the grid holds, inside_volume(phi_dynamic) -
    /// inside_volume(phi_static); it checks the accounting against renormalization and clamps.
    double snow_volume() const;
    const ScanConversion& scan() const { return m_scan; }
    const SimulationSettings& settings() const { return m_settings; }
    double angle_of_repose_deg() const { return m_deposition.settings().angle_of_repose_deg; }
    /// The snow one wind package carries, m^3.
    double package_volume() const { return m_deposition.package_volume(); }
    int half_width_voxels() const { return m_half_width; }

    /// Replace the whole state (checkpoint restore); packages, accounting and the frame counter.
    void restore(openvdb::FloatGrid::Ptr phi_dynamic, std::vector<SnowPackage> packages,
                 const Accounting& accounting, int frames_done, uint64_t next_id);
    std::vector<SnowPackage> packages() const { return {m_queue.begin(), m_queue.end()}; }
    uint64_t next_package_id() const { return m_next_id; }

private:
    void flush(std::vector<SnowPackage>& batch, std::vector<TraceResult>& results, FrameTimings& t);
    bool can_receive(const openvdb::Vec3d& x, const LevelSetSampler& phi_static,
                     const openvdb::Int32Grid::ConstAccessor& closest) const;
    /// A lineage's last package is done: @a lost_m3 of it stays out of the snow. @a how is lost or
    /// stuck for a trace that ended it, stable for a remainder its site could not place.
    void drain_queue(FrameTimings& timings);
    /// limit_to_angle_of_repose, and the snow it takes off queued as slide packages; their count.
    size_t release_unstable_snow(FrameTimings& timings);
    /// drift_snow over the landed snow, renormalized and booked.
    void drift_landed_snow(FrameTimings& timings);
    void end_lineage(const SnowPackage& package, double lost_m3, TraceOutcome how);
    TraceSettings trace_settings() const;
    void place_patch(double z_emit);

    SimulationSettings m_settings;
    ScanConversion m_scan;
    openvdb::FloatGrid::Ptr m_phi_static;
    openvdb::FloatGrid::Ptr m_phi_dynamic;
    std::vector<uint8_t> m_receive;
    WindFieldPtr m_wind;
    SnowDeposition m_deposition;
    bool m_all_receive = true;
    int m_half_width = 0;
    EmissionPatch m_patch;
    size_t m_total_packages = 0;
    openvdb::BBoxd m_static_bounds;
    double m_static_top_z = 0.0;  ///< highest_surface_z(phi_static): a sheet's collides above its quads
    std::deque<SnowPackage> m_queue;
    Accounting m_accounting;
    DriftFrame m_last_drift;
    uint64_t m_next_id = 0;
    int m_frame = 0;
    bool m_solids_changed = false;
    std::function<bool()> m_interrupter;
    void check_interrupter() const;  ///< phi_dynamic changed since the wind last saw it
    double m_initial_wind_s = 0.0;
};

} // namespace snowpipe
