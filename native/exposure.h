/// @file exposure.h
/// @brief The exposure method (snow.method = "exposure"): a fast preview of a shot's snow layout
/// from the share of the snowfall each surface sees, without tracing packages. The paper names
/// such a stable-point-only buildup as future work (section 6).
///
/// For every place snow can lie (a floor, floors.h) and every wall that catches snow, rays cast
/// up the snowfall direction (vertical, or tilted by a constant wind over the fall speed) through
/// a cone of snow.spread_deg find the share of the snowfall that reaches it unoccluded (Embree,
/// ray_scene.h). The depth follows from it:
///
///   vertical depth = snowfall_depth_m * exposure * projected-area factor / n_z,
///
/// where exposure * factor = sum_k visible_k max(0, n . w_k) / sum_k max(0, up . w_k) over the
/// stratified directions w_k, so open level ground gets exactly snowfall_depth_m. Floors that
/// theta_AOR cannot hold (paper 4.1), or that may not keep snow (snowpipe:receive), and walls,
/// keep nothing: that snow slides down the floors to the nearest one that holds, falls past
/// every surface (lost off the scene) or finds no downhill (unresolved); nothing is dropped
/// unaccounted. Where a cap ends at a free edge the snow top is kept within theta_AOR of it
/// (slope at most tan(90 - theta_AOR)), and piles that slid together spread until every snow
/// slope holds; the snow shaved off at an edge falls over it (drip lines).
///
/// Sim frame throughout: metres, Z up, seconds. Frame i of n holds i/n of the final depth.
#pragma once

#include "floors.h"
#include "levelset.h"
#include "ray_scene.h"
#include "scan_convert.h"

#include <cstdint>
#include <memory>
#include <vector>

namespace snowpipe {

struct ExposureSettings {
    double voxel_size_m = 0.01;
    double temperature_c = -5.0;
    double snowfall_depth_m = 0.25;   ///< fresh depth on open level ground by the last frame
    double spread_deg = 10.0;         ///< half-angle of the cone of snowfall directions, [0, 45]
    openvdb::Vec3d wind_mps{0.0};     ///< the constant wind, sim frame
    double fall_speed_mps = 1.0;      ///< the snow's terminal fall speed in still air
    uint64_t seed = 1;
    int frame_count = 1;
    /// Rays per sample, stratified over the cone on a square grid of (solid angle, azimuth) cells.
    int rays_per_sample = 64;
    /// Passes of volume-conserving depth diffusion between neighbouring floors (exposure noise).
    int smoothing_passes = 2;
    int half_width_voxels = 5;        ///< the level sets' narrow band
    double sheet_half_thickness_voxels = 1.5;
};

/// Where the shot's snowfall went, m^3, over the whole shot (frame i of n holds i/n of each).
/// caught = deposited + lost_off_scene + unresolved.
struct ExposureTotals {
    double caught = 0.0;          ///< the snowfall that met the scene's surfaces
    double deposited = 0.0;       ///< what the floors hold at the end
    double moved = 0.0;           ///< part of deposited: slid or fell there from elsewhere
    double lost_off_scene = 0.0;  ///< slid or fell past every surface
    double unresolved = 0.0;      ///< no downhill to follow (a level surface that keeps no snow)
    uint64_t floor_samples = 0;
    uint64_t wall_samples = 0;
    uint64_t rays = 0;
    /// The largest amount (metres) by which a snow top still rises above what theta_AOR allows
    /// next to it after the relaxation: its convergence, for the logs and tests.
    double slope_excess_m = 0.0;
};

struct ExposureTimings {
    double exposure_s = 0.0;   ///< rays, slides and the slope relaxation (first frame only)
    double level_set_s = 0.0;  ///< phi_dynamic from the depth, renormalized
};

class ExposureSnow {
public:
    /// @param points_m   scene vertices, metres, sim frame
    /// @param triangles  vertex indices
    /// @param receive    per triangle: may it keep snow (snowpipe:receive)
    /// @throw std::invalid_argument for bad settings (spread outside [0, 45] degrees, a wind
    ///        whose updraft keeps the snow from falling, ...) or inconsistent input
    ExposureSnow(const ExposureSettings& settings, const std::vector<openvdb::Vec3d>& points_m,
                 const std::vector<openvdb::Vec3I>& triangles, const std::vector<uint8_t>& receive);

    /// Advance one frame: phi_dynamic then holds (frames done) / frame_count of the final depth.
    /// The first call computes the final depth.
    ExposureTimings simulate_frame();

    int frames_done() const { return m_frame; }
    /// Share of the final depth phi_dynamic holds now.
    double frame_share() const { return double(m_frame) / m_settings.frame_count; }
    const ExposureTotals& totals() const { return m_totals; }
    double angle_of_repose_deg() const { return m_angle_of_repose; }
    /// Unit vector along which the snow travels (sim frame).
    const openvdb::Vec3d& snowfall_direction() const { return m_fall; }
    const ExposureSettings& settings() const { return m_settings; }
    const ScanConversion& scan() const { return m_scan; }
    int half_width_voxels() const { return m_settings.half_width_voxels; }

    const openvdb::FloatGrid& phi_static() const { return *m_scan.phi_static; }
    const openvdb::FloatGrid& phi_dynamic() const { return *m_phi_dynamic; }
    /// As SnowSimulation::phi_snow.
    openvdb::FloatGrid::Ptr phi_snow(double cover_thickness_voxels = 0.0, int half_width_voxels = 0,
                                     const openvdb::FloatGrid* phi_dynamic = nullptr) const;
    /// Measured snow volume, m^3: inside_volume(phi_dynamic) - inside_volume(phi_static).
    double snow_volume() const;

    /// The floors and their final vertical depth (metres); empty before the first frame.
    const FloorSet& floors() const { return *m_floors; }
    const std::vector<double>& final_depth() const { return m_depth; }

    /// Resume after @a frames_done frames (checkpoint restore): the depth is recomputed, it
    /// depends on the settings and the scene only.
    void restore(int frames_done);

private:
    struct Release;
    void compute_final_depth();
    void expose(std::vector<Release>& releases);
    void smooth();
    void shave_free_edges(std::vector<Release>& releases);
    void spread_piles(std::vector<Release>& releases);
    void settle(std::vector<Release>& releases);
    int64_t slide_from(int64_t floor) const;
    void rebuild_phi_dynamic();
    bool receives(const openvdb::Vec3d& x) const;

    ExposureSettings m_settings;
    double m_angle_of_repose = 0.0;
    double m_max_slope = 0.0;          ///< tan(90 - theta_AOR): the steepest snow top that holds
    openvdb::Vec3d m_fall{0.0, 0.0, -1.0};
    ScanConversion m_scan;
    std::vector<uint8_t> m_receive;
    bool m_all_receive = true;
    std::unique_ptr<RayScene> m_rays;
    std::unique_ptr<FloorSet> m_floors;
    std::vector<double> m_depth;       ///< final vertical depth per floor, metres
    bool m_computed = false;
    ExposureTotals m_totals;
    openvdb::FloatGrid::Ptr m_phi_dynamic;
    int m_frame = 0;
};

} // namespace snowpipe
