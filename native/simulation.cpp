#include "simulation.h"

#include "repose.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <chrono>
#include <cmath>
#include <stdexcept>

namespace snowpipe {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0)
{
    return std::chrono::duration<double>(Clock::now() - t0).count();
}

/// Deposits that overlap any point of open ground in one frame's snowfall, at least.
constexpr double kDepositsPerFrame = 4.0;

DepositSettings deposit_settings(const SimulationSettings& s)
{
    if (!(s.voxel_size_m > 0.0)) throw std::invalid_argument("voxel size must be > 0");
    if (!(s.deposit_height_voxels > 0.0)) throw std::invalid_argument("deposit height must be > 0 voxels");
    DepositSettings d;
    d.angle_of_repose_deg = angle_of_repose(s.temperature_c);
    d.package_radius_m = s.package_radius_m;
    // A frame's snowfall must cover the ground with several overlapping deposits, or a thin frame
    // (a long shot, light snow) publishes a lattice of separate caps; never below a tenth of a voxel.
    const double per_frame = s.snowfall_depth_m / std::max(1, s.frame_count);
    const double covering = per_frame / (kDepositsPerFrame * shape_volume_coefficient(s.alpha));
    d.deposit_height_m = std::max(0.1 * s.voxel_size_m, std::min(s.deposit_height_voxels * s.voxel_size_m, covering));
    d.alpha = s.alpha;
    d.min_remainder_fraction = s.min_remainder_fraction;
    return d;
}
} // namespace

SnowSimulation::SnowSimulation(const SimulationSettings& settings,
                               const std::vector<openvdb::Vec3d>& points_m,
                               const std::vector<openvdb::Vec3I>& triangles,
                               const std::vector<uint8_t>& receive, WindFieldPtr wind)
    : m_settings(settings), m_receive(receive), m_wind(std::move(wind)),
      m_deposition(deposit_settings(settings))
{
    const SimulationSettings& s = m_settings;
    if (s.propagation_buffer < 1) throw std::invalid_argument("propagation buffer must be >= 1");
    if (s.frame_count < 1) throw std::invalid_argument("frame count must be >= 1");
    if (!(s.snowfall_depth_m > 0.0)) throw std::invalid_argument("snowfall depth must be > 0");
    if (receive.size() != triangles.size())
        throw std::invalid_argument("receive flags must have one entry per triangle");
    if (!m_wind) m_wind = std::make_shared<ConstantWind>(openvdb::Vec3d(0.0));
    m_all_receive = std::all_of(m_receive.begin(), m_receive.end(), [](uint8_t r) { return r != 0; });
    m_half_width = narrow_band_half_width(s.package_radius_m, s.voxel_size_m);
    m_scan = scan_convert(points_m, triangles, s.voxel_size_m, m_half_width,
                          s.sheet_half_thickness_voxels * s.voxel_size_m);
    m_phi_static = m_scan.phi_static;
    m_phi_dynamic = m_phi_static->deepCopy();
    m_phi_static->setName("phi_static");
    m_phi_dynamic->setName("surface");
    // The wind must see the scene before the first package is emitted (a fluid's initial solve).
    const auto wind_start = Clock::now();
    m_wind->update_solids(*m_phi_dynamic);
    m_initial_wind_s = seconds_since(wind_start);

    for (const auto& p : points_m) m_static_bounds.expand(p);
    m_static_top_z = highest_surface_z(*m_phi_static);  // emission_patch keeps it at least the bound's top
    const EmissionPlan plan = plan_emission(s, m_static_bounds, m_wind->global_velocity());
    m_patch = plan.patch;
    m_total_packages = static_cast<size_t>(plan.total_packages);
}

EmissionPatch emission_patch(const SimulationSettings& s, const openvdb::BBoxd& bounds_m,
                             const openvdb::Vec3d& u, double z_emit, double landing_top_z)
{
    const openvdb::Vec3d lo = bounds_m.min(), hi = bounds_m.max();
    const double extent = std::max(hi[0] - lo[0], hi[1] - lo[1]);
    const double margin = std::max(2.0 * s.package_radius_m, 0.05 * extent);
    const openvdb::Vec2d footprint_lo(lo[0] - margin, lo[1] - margin);
    const openvdb::Vec2d footprint_hi(hi[0] + margin, hi[1] + margin);
    // Packages fall at v_t and drift with the wind (they leave at its velocity), so the patch
    // sits upwind of the footprint by the drift over the fall to the top they land on, and is
    // stretched by the drift over the bound's height below it, so that every surface from there
    // down to the bound's bottom gets the footprint's full share of snowfall. That top is not
    // the bound's: a sheet collides a voxel and a half above its quads, and snow lifts
    // everything; placed for the bare quads, 8 m/s over 0.15 m left the downwind metre short.
    // The area depends on neither z_emit nor the top: the package count stays snowfall_depth_m's.
    // u is the far-field wind: the scene's centre may sit in a building's wake.
    const double t_high = (z_emit - std::max(landing_top_z, hi[2])) / s.fall_speed_mps;
    const double t_low = t_high + (hi[2] - lo[2]) / s.fall_speed_mps;
    EmissionPatch patch;
    patch.z = z_emit;
    for (int a = 0; a < 2; ++a) {
        patch.lo[a] = footprint_lo[a] - std::max(u[a] * t_low, u[a] * t_high);
        patch.hi[a] = footprint_hi[a] - std::min(u[a] * t_low, u[a] * t_high);
    }
    return patch;
}

EmissionPlan plan_emission(const SimulationSettings& s, const openvdb::BBoxd& bounds_m,
                           const openvdb::Vec3d& wind_mps)
{
    EmissionPlan plan;
    plan.half_width_voxels = narrow_band_half_width(s.package_radius_m, s.voxel_size_m);
    plan.patch = emission_patch(s, bounds_m, wind_mps,
                                bounds_m.max()[2] + s.package_radius_m + (plan.half_width_voxels + 2) * s.voxel_size_m,
                                bounds_m.max()[2]);
    plan.package_volume_m3 = SnowDeposition(deposit_settings(s)).package_volume();
    plan.total_packages = static_cast<uint64_t>(
        std::llround(s.snowfall_depth_m * plan.patch.area() / plan.package_volume_m3));
    return plan;
}

void SnowSimulation::place_patch(double z_emit)
{
    // The top the packages land on: the bare scene's, raised by the snowfall so far and half
    // this frame's. The snow's own highest point would follow its lumps, and one voxel of
    // height is u / v_t voxels of drift.
    const double fallen = m_settings.snowfall_depth_m * (m_frame + 0.5) / m_settings.frame_count;
    m_patch = snowpipe::emission_patch(m_settings, m_static_bounds, m_wind->global_velocity(), z_emit,
                                       m_static_top_z + fallen);
}

size_t SnowSimulation::packages_for_frame(int frame_index) const
{
    const auto share = [&](int f) {
        return static_cast<size_t>((static_cast<unsigned __int128>(m_total_packages) * f) /
                                   m_settings.frame_count);
    };
    if (frame_index < 0 || frame_index >= m_settings.frame_count) return 0;
    return share(frame_index + 1) - share(frame_index);
}

double SnowSimulation::volume_in_flight() const
{
    double v = 0.0;
    for (const auto& p : m_queue) v += p.volume_m3;
    return v;
}

openvdb::FloatGrid::Ptr SnowSimulation::phi_snow(double cover_thickness_voxels, int half_width_voxels,
                                                 const openvdb::FloatGrid* phi_dynamic) const
{
    // Slivers thinner than a twentieth of a voxel are renormalization noise, not snow.
    return snow_level_set(phi_dynamic ? *phi_dynamic : *m_phi_dynamic, *m_phi_static, 0.05 * m_settings.voxel_size_m,
                          requested_band(half_width_voxels, m_half_width),
                          cover_thickness_voxels * m_settings.voxel_size_m);
}

double SnowSimulation::snow_volume() const
{
    // phi_D <= phi_S, so the snow (phi_D minus phi_S) has exactly the difference of their volumes,
    // by the estimator the deposits book theirs with.
    return inside_volume_difference(*m_phi_dynamic, *m_phi_static);
}

bool SnowSimulation::can_receive(const openvdb::Vec3d& x, const LevelSetSampler& phi_static,
                                 const openvdb::Int32Grid::ConstAccessor& closest) const
{
    // Only bare solid surface can refuse snow; snow that already lies there keeps more.
    if (phi_static.value(x) > 0.5 * m_settings.voxel_size_m) return true;
    const openvdb::Coord ijk = openvdb::Coord::round(m_phi_static->transform().worldToIndex(x));
    const int32_t triangle = closest.getValue(ijk);
    return triangle < 0 || size_t(triangle) >= m_receive.size() || m_receive[triangle] != 0;
}

TraceSettings SnowSimulation::trace_settings() const
{
    TraceSettings t;
    t.deposition = &m_deposition;
    t.package_radius_m = m_settings.package_radius_m;
    t.flake.fall_speed_mps = m_settings.fall_speed_mps;
    const double reach = m_half_width * m_settings.voxel_size_m + m_settings.package_radius_m;
    const openvdb::CoordBBox active = active_bounds(*m_phi_dynamic);
    openvdb::BBoxd bounds = m_static_bounds;
    if (!active.empty()) {
        bounds.expand(m_phi_dynamic->transform().indexToWorld(active.min()));
        bounds.expand(m_phi_dynamic->transform().indexToWorld(active.max()));
    }
    t.domain_lo = openvdb::Vec3d(std::min(bounds.min()[0], m_patch.lo[0]) - reach,
                                 std::min(bounds.min()[1], m_patch.lo[1]) - reach,
                                 bounds.min()[2] - reach);
    t.domain_hi = openvdb::Vec3d(std::max(bounds.max()[0], m_patch.hi[0]) + reach,
                                 std::max(bounds.max()[1], m_patch.hi[1]) + reach,
                                 m_patch.z + reach);
    const double extent = (t.domain_hi - t.domain_lo).length();
    t.steps_per_trace = static_cast<uint32_t>(std::min(1e6, 8.0 * extent / m_settings.voxel_size_m + 64));
    t.max_steps = 16 * t.steps_per_trace;
    return t;
}

FrameTimings SnowSimulation::simulate_frame()
{
    FrameTimings timings;
    const SimulationSettings& s = m_settings;
    // Emit above everything, snow included: snow can rise beyond the scene's bound (Fig. 9).
    const openvdb::CoordBBox active = active_bounds(*m_phi_dynamic);
    const double top = active.empty() ? m_static_bounds.max()[2]
                                      : m_phi_dynamic->transform().indexToWorld(active.max())[2];
    const double new_z = std::max(top, m_static_bounds.max()[2]) + s.package_radius_m + 2.0 * s.voxel_size_m;
    place_patch(new_z);

    const size_t count = packages_for_frame(m_frame);
    std::vector<SnowPackage> emitted =
        emit_wind_packages(m_patch, m_next_id, count, m_deposition.package_volume(), s.seed, *m_wind,
                           s.fall_speed_mps);
    m_next_id += count;
    m_accounting.packages_emitted += count;
    for (auto& p : emitted) {
        m_accounting.volume_emitted += p.volume_m3;
        m_queue.push_back(p);
    }

    drain_queue(timings);
    // The wind moves the landed snow before the angle of repose is enforced, so that a scoop's
    // walls are limited to theta_AOR like any other slope.
    drift_landed_snow(timings);
    // Deposits side by side may leave the snow steeper than theta_AOR allows; what lies above
    // the stable surface slides on, and may itself land somewhere too steep: a few rounds.
    for (int round = 0; round < s.repose_rounds && release_unstable_snow(timings) > 0; ++round)
        drain_queue(timings);
    if (s.settle_iterations > 0) {
        const auto t0 = Clock::now();
        if (settle_snow(*m_phi_dynamic, *m_phi_static, s.settle_iterations) > 0) m_solids_changed = true;
        timings.renormalize_s += seconds_since(t0);
    }
    // The wind sees the frame's snow once, at its end: a frame adds a small fraction of a fluid
    // cell, and classifying all cells after every flush cost more than the deposits themselves.
    if (m_solids_changed) {
        const auto t0 = Clock::now();
        m_wind->update_solids(*m_phi_dynamic);
        check_interrupter();  // a solve the interrupter stopped left the wind half solved
        m_solids_changed = false;
        timings.wind_s += seconds_since(t0);
    }
    ++m_frame;
    return timings;
}

void SnowSimulation::drift_landed_snow(FrameTimings& timings)
{
    m_last_drift = DriftFrame();
    if (!m_settings.drift.enabled) return;
    check_interrupter();
    const auto t0 = Clock::now();
    openvdb::MaskGrid changed(false);
    changed.setTransform(m_phi_dynamic->transform().copy());
    m_last_drift = drift_snow(*m_phi_dynamic, *m_phi_static, *m_wind, m_settings.drift, changed);
    if (!changed.tree().empty()) {
        renormalize_local(*m_phi_dynamic, *m_phi_static, changed);
        m_solids_changed = true;
    }
    m_accounting.volume_deposited += m_last_drift.applied_m3;
    m_accounting.volume_drifted += m_last_drift.applied_m3;
    timings.drift_s += seconds_since(t0);
}

void SnowSimulation::set_interrupter(std::function<bool()> interrupter)
{
    m_interrupter = std::move(interrupter);
    m_wind->set_interrupter(m_interrupter);
}

void SnowSimulation::check_interrupter() const
{
    if (m_interrupter && m_interrupter()) throw SimulationInterrupted();
}

void SnowSimulation::drain_queue(FrameTimings& timings)
{
    const TraceSettings trace = trace_settings();
    while (!m_queue.empty()) {
        check_interrupter();
        const size_t n = std::min<size_t>(m_queue.size(), size_t(m_settings.propagation_buffer));
        std::vector<SnowPackage> batch(m_queue.begin(), m_queue.begin() + n);
        m_queue.erase(m_queue.begin(), m_queue.begin() + n);
        std::vector<TraceResult> results(n);
        const auto t0 = Clock::now();
        tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 1), [&](const tbb::blocked_range<size_t>& r) {
            LevelSetSampler dynamic(*m_phi_dynamic), solid(*m_phi_static);
            auto closest = m_scan.closest_triangle->getConstAccessor();
            const ReceiveTest receive = [&](const openvdb::Vec3d& x) {
                return m_all_receive || can_receive(x, solid, closest);
            };
            for (size_t i = r.begin(); i < r.end(); ++i)
                results[i] = trace_package(batch[i], dynamic, *m_wind, receive, trace);
        });
        timings.trace_s += seconds_since(t0);
        flush(batch, results, timings);
    }
}

size_t SnowSimulation::release_unstable_snow(FrameTimings& timings)
{
    const auto t0 = Clock::now();
    openvdb::MaskGrid changed(false);
    changed.setTransform(m_phi_dynamic->transform().copy());
    const SlidSnow slid = limit_to_angle_of_repose(*m_phi_dynamic, *m_phi_static, angle_of_repose_deg(),
                                                   0.1 * m_settings.voxel_size_m, changed);
    renormalize_local(*m_phi_dynamic, *m_phi_static, changed);
    timings.deposit_s += seconds_since(t0);
    if (slid.destinations.empty()) return 0;
    m_solids_changed = true;
    m_accounting.volume_deposited -= slid.total_m3;
    m_accounting.volume_slid += slid.total_m3;
    // The snow goes on as packages of about a package's volume each, gathered in column order,
    // from where it comes to rest: as slide packages a quarter radius above the surface there, or,
    // where its slope ran off every surface, falling from the edge as flakes.
    const double package = m_deposition.package_volume();
    const double r = m_settings.package_radius_m;
    size_t made = 0;
    double carried = 0.0, handed_out = 0.0;
    for (size_t c = 0; c < slid.destinations.size(); ++c) {
        carried += slid.volumes_m3[c];
        const bool last = c + 1 == slid.destinations.size();
        if (carried < package && !last) continue;
        SnowPackage p;
        p.id = m_next_id++;
        p.kind = slid.fell_off[c] ? PackageKind::wind_package : PackageKind::slide_package;
        // The last one takes what is left to the last bit, so that the books balance exactly.
        p.volume_m3 = last ? slid.total_m3 - handed_out : carried;
        p.flake.position = slid.destinations[c] + openvdb::Vec3d(0.0, 0.0, (slid.fell_off[c] ? 1.0 : 0.25) * r);
        uint64_t stream = p.id;
        p.rng_state = splitmix64(stream);
        p.has_deposited = 1;
        handed_out += p.volume_m3;
        carried = 0.0;
        m_queue.push_back(p);
        ++made;
    }
    m_accounting.packages_slid += made;
    return made;
}

void SnowSimulation::end_lineage(const SnowPackage& package, double lost_m3, TraceOutcome how)
{
    m_accounting.volume_lost += lost_m3;
    if (how == TraceOutcome::stable) m_accounting.volume_unresolved += lost_m3;
    if (package.has_deposited) {
        ++m_accounting.packages_deposited;
    } else {
        ++m_accounting.packages_lost;
        if (how == TraceOutcome::stuck) ++m_accounting.packages_stuck;
    }
}

void SnowSimulation::flush(std::vector<SnowPackage>& batch, std::vector<TraceResult>& results,
                           FrameTimings& timings)
{
    const auto t0 = Clock::now();
    openvdb::MaskGrid changed(false);
    changed.setTransform(m_phi_dynamic->transform().copy());
    std::vector<SnowPackage> requeue;
    LevelSetSampler solid(*m_phi_static);
    auto closest = m_scan.closest_triangle->getConstAccessor();
    const ReceiveTest receive = [&](const openvdb::Vec3d& x) { return can_receive(x, solid, closest); };
    const ReceiveTest* footprint_receive = m_all_receive ? nullptr : &receive;
    // Carried out in sequence (paper 4.4): each propagation sees the ones before it.
    constexpr size_t kInterruptEvery = 256;
    for (size_t i = 0; i < batch.size(); ++i) {
        if (i % kInterruptEvery == kInterruptEvery - 1) check_interrupter();
        SnowPackage& package = batch[i];
        const TraceResult& result = results[i];
        if (result.outcome == TraceOutcome::lost || result.outcome == TraceOutcome::stuck) {
            end_lineage(package, package.volume_m3, result.outcome);
            continue;
        }
        if (result.outcome == TraceOutcome::in_flight) {
            requeue.push_back(package);
            continue;
        }
        // The trace saw phi_dynamic as it was before this flush; earlier deposits of this flush
        // may have raised the surface around the site since, so find it again on the grid as it is.
        const LevelSetSampler current(*m_phi_dynamic);
        const openvdb::Vec3d x_s = current.closest_point(result.site.point);
        const DepositSite site = m_deposition.find_site(current, x_s, m_all_receive ? ReceiveTest() : receive);
        if (!site.accepted) {
            package.kind = PackageKind::slide_package;
            package.flake.position = x_s;
            requeue.push_back(package);
            continue;
        }
        const DepositOutcome outcome =
            m_deposition.deposit(*m_phi_dynamic, site, package.volume_m3, footprint_receive, changed);
        m_accounting.propagations += outcome.propagations;
        m_accounting.volume_deposited += outcome.deposited_m3;
        SnowPackage rest = package;
        rest.volume_m3 = package.volume_m3 - outcome.deposited_m3;
        if (outcome.deposited_m3 > 0.0) rest.has_deposited = 1;
        if (outcome.remainder_moves) {
            rest.id = m_next_id++;
            rest.kind = PackageKind::slide_package;
            rest.flake.position = outcome.next_position;
            rest.flake.velocity = openvdb::Vec3d(0.0);
            rest.glide_steps = outcome.glide_steps;
            // The steps carry over: the whole lineage shares one step budget, so a remainder whose
            // sites hold nothing cannot cycle for ever.
            requeue.push_back(rest);
        } else {
            end_lineage(rest, rest.volume_m3, TraceOutcome::stable);
        }
    }
    timings.deposit_s += seconds_since(t0);

    const auto t1 = Clock::now();
    if (m_settings.localized_renormalization) renormalize_local(*m_phi_dynamic, *m_phi_static, changed);
    else renormalize_full(*m_phi_dynamic, *m_phi_static);
    ++m_accounting.flushes;
    timings.renormalize_s += seconds_since(t1);

    if (!changed.tree().empty()) m_solids_changed = true;
    for (auto& p : requeue) m_queue.push_back(p);
}

void SnowSimulation::restore(openvdb::FloatGrid::Ptr phi_dynamic, std::vector<SnowPackage> packages,
                             const Accounting& accounting, int frames_done, uint64_t next_id)
{
    phi_dynamic->setTransform(m_phi_static->transform().copy());
    m_phi_dynamic = std::move(phi_dynamic);
    m_phi_dynamic->setName("surface");
    m_wind->update_solids(*m_phi_dynamic);
    m_queue.assign(packages.begin(), packages.end());
    m_accounting = accounting;
    m_frame = frames_done;
    m_next_id = next_id;
}

} // namespace snowpipe
