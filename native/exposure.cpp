#include "exposure.h"

#include "deposit.h"
#include "transport.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <queue>
#include <stdexcept>

namespace snowpipe {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

constexpr double kMaxSpreadDeg = 45.0;
/// Rays start this many voxels off the surface, clear of the level set's rounding of the mesh,
/// and at most kMaxRayLiftVoxels along a grazing ray.
constexpr double kRayOffsetVoxels = 0.75;
constexpr double kMaxRayLiftVoxels = 4.0;
/// A snow top this close (in voxels) to what theta_AOR allows counts as holding.
constexpr double kSlopeToleranceVoxels = 1e-4;
constexpr int kSettleRounds = 6;
constexpr int kMaxPileIterations = 4000;
/// Diffusion weight per neighbour pair and pass (stable below 1/4 for four neighbours).
constexpr double kSmoothingWeight = 0.125;
/// Snow slides over floors that do not hold it only where they fall away by more than this
/// (tan 2 degrees): on a level one that may not keep snow it stays unresolved, not going round.
constexpr double kSlideSlope = 0.0349;
/// Where snow that finds no holding floor ends.
constexpr int64_t kOffScene = -1, kUnresolved = -2;
const double kInf = std::numeric_limits<double>::infinity();
} // namespace

/// Snow that cannot stay where it is, to be slid down from @a floor (-1: nothing beneath it,
/// so it falls off the scene).
struct ExposureSnow::Release {
    int64_t floor;
    double volume_m3;
    /// The floor that shed it, -1 for snow that never lay on one: should the slide bring it
    /// back there, that floor cannot keep it and it stays unresolved (no going round).
    int64_t source = -1;
};

ExposureSnow::ExposureSnow(const ExposureSettings& settings, const std::vector<openvdb::Vec3d>& points_m,
                           const std::vector<openvdb::Vec3I>& triangles, const std::vector<uint8_t>& receive)
    : m_settings(settings), m_receive(receive)
{
    const ExposureSettings& s = m_settings;
    if (!(s.voxel_size_m > 0.0)) throw std::invalid_argument("voxel size must be > 0");
    if (!(s.snowfall_depth_m > 0.0)) throw std::invalid_argument("snowfall depth must be > 0");
    if (s.frame_count < 1) throw std::invalid_argument("frame count must be >= 1");
    if (!(s.spread_deg >= 0.0 && s.spread_deg <= kMaxSpreadDeg))
        throw std::invalid_argument("spread must lie in [0, 45] degrees");
    if (s.rays_per_sample < 1) throw std::invalid_argument("rays per sample must be >= 1");
    if (!(s.fall_speed_mps > 0.0)) throw std::invalid_argument("fall speed must be > 0");
    if (s.half_width_voxels < 3) throw std::invalid_argument("narrow band half-width must be >= 3 voxels");
    if (s.smoothing_passes < 0) throw std::invalid_argument("smoothing passes must be >= 0");
    if (receive.size() != triangles.size())
        throw std::invalid_argument("receive flags must have one entry per triangle");
    const openvdb::Vec3d velocity = s.wind_mps + openvdb::Vec3d(0.0, 0.0, -s.fall_speed_mps);
    if (!(velocity[2] < -1e-6 * velocity.length()))
        throw std::invalid_argument("the wind's upward component is at least the fall speed: the snow never falls");
    m_fall = velocity.unit();
    m_angle_of_repose = angle_of_repose(s.temperature_c);
    const double t = std::tan(m_angle_of_repose * M_PI / 180.0);
    m_max_slope = t > 1e-6 ? 1.0 / t : 1e6;
    m_all_receive = std::all_of(m_receive.begin(), m_receive.end(), [](uint8_t r) { return r != 0; });

    m_scan = scan_convert(points_m, triangles, s.voxel_size_m, s.half_width_voxels,
                          s.sheet_half_thickness_voxels * s.voxel_size_m);
    m_phi_dynamic = m_scan.phi_static->deepCopy();
    m_phi_dynamic->setName("surface");
    m_rays = std::make_unique<RayScene>(points_m, triangles);
    m_floors = std::make_unique<FloorSet>(*m_scan.phi_static, m_angle_of_repose,
                                          [&](const openvdb::Vec3d& x) { return receives(x); });
}

bool ExposureSnow::receives(const openvdb::Vec3d& x) const
{
    if (m_all_receive) return true;
    const openvdb::Coord ijk = openvdb::Coord::round(m_scan.phi_static->transform().worldToIndex(x));
    const int32_t triangle = m_scan.closest_triangle->tree().getValue(ijk);
    return triangle < 0 || size_t(triangle) >= m_receive.size() || m_receive[triangle] != 0;
}

ExposureTimings ExposureSnow::simulate_frame()
{
    ExposureTimings timings;
    if (!m_computed) {
        const auto t0 = Clock::now();
        compute_final_depth();
        timings.exposure_s = seconds_since(t0);
    }
    if (m_frame < m_settings.frame_count) ++m_frame;
    const auto t1 = Clock::now();
    rebuild_phi_dynamic();
    timings.level_set_s = seconds_since(t1);
    return timings;
}

void ExposureSnow::restore(int frames_done)
{
    if (frames_done < 0 || frames_done > m_settings.frame_count)
        throw std::invalid_argument("restore: frames done outside the shot's frames");
    if (!m_computed) compute_final_depth();
    m_frame = frames_done;
    rebuild_phi_dynamic();
}

openvdb::FloatGrid::Ptr ExposureSnow::phi_snow(double cover_thickness_voxels, int half_width_voxels,
                                               const openvdb::FloatGrid* phi_dynamic) const
{
    // Slivers thinner than a twentieth of a voxel are renormalization noise, not snow.
    return snow_level_set(phi_dynamic ? *phi_dynamic : *m_phi_dynamic, *m_scan.phi_static, 0.05 * m_settings.voxel_size_m,
                          requested_band(half_width_voxels, m_settings.half_width_voxels),
                          cover_thickness_voxels * m_settings.voxel_size_m);
}

double ExposureSnow::snow_volume() const
{
    // Deep snow's interior is inside tiles of phi_dynamic where phi_static has outside ones, so
    // the whole grids are compared (inside_volume_difference sums their leaves only).
    return inside_volume(*m_phi_dynamic) - inside_volume(*m_scan.phi_static);
}

void ExposureSnow::rebuild_phi_dynamic()
{
    const double share = frame_share();
    std::vector<double> depth(m_depth.size());
    for (size_t f = 0; f < depth.size(); ++f) depth[f] = share * m_depth[f];
    openvdb::MaskGrid changed(false);
    changed.setTransform(m_scan.phi_static->transform().copy());
    m_phi_dynamic = snow_covered_surface(*m_scan.phi_static, *m_floors, depth, m_settings.half_width_voxels, changed);
    renormalize_local(*m_phi_dynamic, *m_scan.phi_static, changed);
}

// --- The final depth ---------------------------------------------------------------------------

void ExposureSnow::compute_final_depth()
{
    m_depth.assign(m_floors->size(), 0.0);
    std::vector<Release> releases;
    expose(releases);
    settle(releases);
    smooth();
    // Snow that slides or falls lands in piles, whose relaxation may send more over an edge:
    // a few rounds of both. What still moves after the last one is reported as unresolved.
    for (int round = 0; round < kSettleRounds; ++round) {
        shave_free_edges(releases);
        spread_piles(releases);
        if (releases.empty()) break;
        if (round + 1 == kSettleRounds) {
            for (const Release& r : releases) m_totals.unresolved += r.volume_m3;
            releases.clear();
            break;
        }
        settle(releases);
    }
    // Snow cannot rise into the solid above it (an overhang's underside).
    const double dx = m_settings.voxel_size_m;
    for (size_t f = 0; f < m_depth.size(); ++f) {
        const double room = (*m_floors)[f].ceiling - (*m_floors)[f].z;
        if (m_depth[f] > room) {
            m_totals.unresolved += (m_depth[f] - room) * dx * dx;
            m_depth[f] = room;
        }
    }
    m_totals.deposited = 0.0;
    for (double d : m_depth) m_totals.deposited += d * dx * dx;
    m_computed = true;
}

void ExposureSnow::expose(std::vector<Release>& releases)
{
    const ExposureSettings& s = m_settings;
    const double dx = s.voxel_size_m;
    const FloorSet& floors = *m_floors;
    const openvdb::Vec3d axis = -m_fall;  // towards where the snow comes from
    openvdb::Vec3d e1, e2;
    tangent_basis(axis, e1, e2);
    const int strata = s.spread_deg > 0.0 ? std::max(1, int(std::lround(std::sqrt(double(s.rays_per_sample))))) : 1;
    const double one_minus_cos = 1.0 - std::cos(s.spread_deg * M_PI / 180.0);
    const double offset = kRayOffsetVoxels * dx;

    // exposure * projected-area factor at a surface point with unit normal n: the stratified
    // directions' unoccluded share of the snowfall through a surface of that orientation, over
    // the snowfall through level ground from the same directions.
    const auto exposure = [&](const openvdb::Vec3d& x, const openvdb::Vec3d& n, uint64_t key, uint64_t& rays) {
        uint64_t state = s.seed * 0x9E3779B97F4A7C15ULL ^ (key + 0x632BE59BD9B4E019ULL);
        splitmix64(state);
        double seen = 0.0, level = 0.0;
        for (int a = 0; a < strata; ++a) {
            for (int b = 0; b < strata; ++b) {
                const double u = (a + uniform01(state)) / strata, v = (b + uniform01(state)) / strata;
                const double cos_t = 1.0 - u * one_minus_cos, sin_t = std::sqrt(std::max(0.0, 1.0 - cos_t * cos_t));
                const double phi = 2.0 * M_PI * v;
                const openvdb::Vec3d w = cos_t * axis + sin_t * (std::cos(phi) * e1 + std::sin(phi) * e2);
                if (w[2] <= 0.0) continue;  // snow does not rise to a surface
                level += w[2];
                const double facing = n.dot(w);
                if (facing <= 0.0) continue;
                ++rays;
                // Start on the ray's own line, a voxel's fraction clear of the surface: an offset
                // along the normal would move a tilted snowfall's shadow by offset * tan(tilt).
                const double lift = std::min(offset / facing, kMaxRayLiftVoxels * dx);
                if (!m_rays->occluded(x + lift * w, w)) seen += facing;
            }
        }
        return level > 0.0 ? seen / level : 0.0;
    };

    // Floors: snow per unit of horizontal area.
    std::vector<double> floor_volume(floors.size(), 0.0);
    std::vector<uint64_t> floor_rays(floors.size(), 0);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, floors.size(), 256), [&](const auto& r) {
        for (size_t f = r.begin(); f < r.end(); ++f) {
            const openvdb::Vec3d& n = floors[f].normal;
            if (n[2] < FloorSet::kMinFloorNz) continue;  // sampled as a wall
            floor_volume[f] = s.snowfall_depth_m * exposure(floors.point(f), n, f, floor_rays[f]) * dx * dx / n[2];
        }
    });

    // Walls: surface voxels (hat-weighted by |phi|, so they sum to the area) too steep for a floor.
    const openvdb::FloatGrid& phi = *m_scan.phi_static;
    struct Wall { openvdb::Coord ijk; double area; openvdb::Vec3d point, normal; };
    openvdb::tree::LeafManager<const openvdb::FloatTree> leaves(phi.tree());
    std::vector<std::vector<Wall>> per_leaf(leaves.leafCount());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, leaves.leafCount(), 8), [&](const auto& r) {
        const LevelSetSampler sampler(phi);
        for (size_t l = r.begin(); l < r.end(); ++l) {
            for (auto it = leaves.leaf(l).cbeginValueOn(); it; ++it) {
                const double value = *it;
                if (std::abs(value) >= dx) continue;
                const openvdb::Vec3d x = phi.transform().indexToWorld(it.getCoord());
                const openvdb::Vec3d n = sampler.normal(x);
                if (n.lengthSqr() == 0.0 || n[2] >= FloorSet::kMinFloorNz || n.dot(axis) <= -std::sin(s.spread_deg * M_PI / 180.0))
                    continue;  // a floor, or facing away from every snowfall direction
                per_leaf[l].push_back({it.getCoord(), dx * dx * (1.0 - std::abs(value) / dx), x - value * n, n});
            }
        }
    });
    std::vector<Wall> walls;
    for (auto& list : per_leaf) walls.insert(walls.end(), list.begin(), list.end());
    std::vector<double> wall_volume(walls.size(), 0.0);
    std::vector<uint64_t> wall_rays(walls.size(), 0);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, walls.size(), 256), [&](const auto& r) {
        for (size_t w = r.begin(); w < r.end(); ++w) {
            const openvdb::Coord& c = walls[w].ijk;
            const uint64_t key = (uint64_t(uint32_t(c.x())) << 42) ^ (uint64_t(uint32_t(c.y())) << 21) ^ uint32_t(c.z())
                                 ^ 0xA5A5A5A5A5A5A5A5ULL;
            wall_volume[w] = s.snowfall_depth_m * exposure(walls[w].point, walls[w].normal, key, wall_rays[w]) * walls[w].area;
        }
    });

    // Held where it fell, or released to slide: in index order, so the sums never depend on threads.
    for (size_t f = 0; f < floors.size(); ++f) {
        m_totals.rays += floor_rays[f];
        if (floors[f].normal[2] < FloorSet::kMinFloorNz) continue;
        ++m_totals.floor_samples;
        m_totals.caught += floor_volume[f];
        if (floors[f].holding()) m_depth[f] += floor_volume[f] / (dx * dx);
        else if (floor_volume[f] > 0.0) releases.push_back({int64_t(f), floor_volume[f]});
    }
    for (size_t w = 0; w < walls.size(); ++w) {
        m_totals.rays += wall_rays[w];
        ++m_totals.wall_samples;
        if (!(wall_volume[w] > 0.0)) continue;
        m_totals.caught += wall_volume[w];
        // It slides off the wall: down the column a voxel out from it.
        openvdb::Vec3d out(walls[w].normal[0], walls[w].normal[1], 0.0);
        if (out.lengthSqr() > 0.0) out.normalize();
        const openvdb::Vec3d x = walls[w].point + dx * out;
        int64_t start = floors.below(int(std::lround(x[0] / dx)), int(std::lround(x[1] / dx)), x[2]);
        if (start >= 0 && floors[size_t(start)].ceiling < x[2])  // out there is solid (a crease): slide from the wall's own column
            start = floors.below(int(std::lround(walls[w].point[0] / dx)), int(std::lround(walls[w].point[1] / dx)), x[2]);
        releases.push_back({start, wall_volume[w]});
    }
}

int64_t ExposureSnow::slide_from(int64_t f) const
{
    const FloorSet& floors = *m_floors;
    const size_t max_steps = 4 * floors.size() + 64;
    for (size_t step = 0; step < max_steps; ++step) {
        if (f < 0) return kOffScene;
        const Floor& floor = floors[size_t(f)];
        if (floor.holding()) return f;
        // Steepest descent over the neighbouring floors; past the scene's edge is steepest.
        int64_t next = kUnresolved;
        double steepest = 0.0;
        for (int n = 0; n < FloorSet::kNeighbours; ++n) {
            int64_t g = -1;
            switch (floors.link(size_t(f), n)) {
            case FloorLink::step_up: continue;
            case FloorLink::connected: g = floors.neighbour(size_t(f), n); break;
            case FloorLink::drop:
                g = floors.below(floor.i + FloorSet::kOffsets[n][0], floor.j + FloorSet::kOffsets[n][1], floor.z);
                break;
            case FloorLink::none: break;
            }
            const double slope = g < 0 ? kInf : (floor.z - floors[size_t(g)].z) / floors.distance(n);
            if (slope > steepest && slope > kSlideSlope) {
                steepest = slope;
                next = g;
            }
        }
        if (next == kUnresolved) return kUnresolved;  // nowhere downhill: a level floor that keeps no snow
        f = next;
    }
    return kUnresolved;
}

void ExposureSnow::settle(std::vector<Release>& releases)
{
    // One slide per starting floor: the path depends on nothing else.
    std::stable_sort(releases.begin(), releases.end(), [](const Release& a, const Release& b) {
        return a.floor != b.floor ? a.floor < b.floor : a.source < b.source;
    });
    std::vector<Release> starts;
    for (const Release& r : releases) {
        if (!starts.empty() && starts.back().floor == r.floor && starts.back().source == r.source)
            starts.back().volume_m3 += r.volume_m3;
        else starts.push_back(r);
    }
    releases.clear();
    std::vector<int64_t> landing(starts.size());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, starts.size(), 64), [&](const auto& r) {
        for (size_t k = r.begin(); k < r.end(); ++k) {
            landing[k] = slide_from(starts[k].floor);
            if (landing[k] >= 0 && landing[k] == starts[k].source) landing[k] = kUnresolved;
        }
    });
    const double dx = m_settings.voxel_size_m;
    for (size_t k = 0; k < starts.size(); ++k) {
        const double v = starts[k].volume_m3;
        if (landing[k] >= 0) {
            m_depth[size_t(landing[k])] += v / (dx * dx);
            m_totals.moved += v;
        } else if (landing[k] == kOffScene) {
            m_totals.lost_off_scene += v;
        } else {
            m_totals.unresolved += v;
        }
    }
}

void ExposureSnow::smooth()
{
    const FloorSet& floors = *m_floors;
    const size_t count = floors.size();
    std::vector<double> flux(2 * count, 0.0);
    for (int pass = 0; pass < m_settings.smoothing_passes; ++pass) {
        // Each pair once, from its -x / -y floor: what one gives the other gains.
        tbb::parallel_for(tbb::blocked_range<size_t>(0, count, 1024), [&](const auto& r) {
            for (size_t f = r.begin(); f < r.end(); ++f) {
                for (int k = 0; k < 2; ++k) {
                    const int64_t g = floors.neighbour(f, 2 * k);
                    const bool pair = floors[f].holding() && g >= 0 && floors[size_t(g)].holding();
                    flux[2 * f + k] = pair ? kSmoothingWeight * (m_depth[f] - m_depth[size_t(g)]) : 0.0;
                }
            }
        });
        for (size_t f = 0; f < count; ++f) {
            for (int k = 0; k < 2; ++k) {
                if (flux[2 * f + k] == 0.0) continue;
                m_depth[f] -= flux[2 * f + k];
                m_depth[size_t(floors.neighbour(f, 2 * k))] += flux[2 * f + k];
            }
        }
    }
}

// --- theta_AOR: free edges and piles -----------------------------------------------------------

namespace {
/// The free edge of floor @a f's snow towards neighbour @a n, if there is one: the highest its
/// snow top may stand there, and the floor that takes what stands above it (-1: it falls off
/// the scene). On a stable floor the edge lies half a column out and the top may rise
/// @a max_slope per metre from it; an unstable floor keeps nothing of its own. Snow on the
/// floor beyond the edge props the top up.
struct FreeEdge {
    bool applies = false;
    double top_limit = 0.0;
    int64_t release_floor = -1;
};

FreeEdge free_edge(const FloorSet& floors, const std::vector<double>& depth, double max_slope, size_t f, int n)
{
    const Floor& floor = floors[f];
    const double reach = max_slope * floors.distance(n);
    const double own = floor.stable ? floor.z + 0.5 * reach : floor.z;
    FreeEdge edge;
    switch (floors.link(f, n)) {
    case FloorLink::step_up:
        break;  // the foot of a wall: the wall props the snow
    case FloorLink::none:
        edge = {true, own, -1};
        break;
    case FloorLink::drop: {
        const int64_t g = floors.below(floor.i + FloorSet::kOffsets[n][0], floor.j + FloorSet::kOffsets[n][1], floor.z);
        edge = {true, g >= 0 ? std::max(own, floors[size_t(g)].z + depth[size_t(g)] + reach) : own, g};
        break;
    }
    case FloorLink::connected: {
        const int64_t g = floors.neighbour(f, n);
        const Floor& other = floors[size_t(g)];
        // Two receiving floors are a pair (spread_piles). Snow may lean on one that keeps none up
        // to its height, and no higher.
        if (!other.receives) edge = {true, std::max(own, other.z + reach), g};
        break;
    }
    }
    return edge;
}
} // namespace

void ExposureSnow::shave_free_edges(std::vector<Release>& releases)
{
    // The highest snow top each receiving floor may have: the lower envelope of cones of slope
    // max_slope over the free edges (multi-source Dijkstra across receiving floors). What stands
    // above it falls over the free edge that bounds it.
    const FloorSet& floors = *m_floors;
    const size_t count = floors.size();
    const double dx = m_settings.voxel_size_m;
    std::vector<double> limit(count, kInf);
    std::vector<int64_t> origin(count, -1);
    using Item = std::pair<double, size_t>;
    std::priority_queue<Item, std::vector<Item>, std::greater<Item>> queue;
    for (size_t f = 0; f < count; ++f) {
        if (!floors[f].receives) continue;
        for (int n = 0; n < FloorSet::kNeighbours; ++n) {
            const FreeEdge edge = free_edge(floors, m_depth, m_max_slope, f, n);
            if (edge.applies && edge.top_limit < limit[f]) {
                limit[f] = edge.top_limit;
                origin[f] = edge.release_floor;
            }
        }
        if (limit[f] < kInf) queue.push({limit[f], f});
    }
    while (!queue.empty()) {
        const auto [value, f] = queue.top();
        queue.pop();
        if (value > limit[f]) continue;
        for (int n = 0; n < FloorSet::kNeighbours; ++n) {
            const int64_t g = floors.neighbour(f, n);
            if (g < 0 || !floors[size_t(g)].receives) continue;
            const double reached = value + m_max_slope * floors.distance(n);
            if (reached < limit[size_t(g)]) {
                limit[size_t(g)] = reached;
                origin[size_t(g)] = origin[f];
                queue.push({reached, size_t(g)});
            }
        }
    }
    const double tolerance = kSlopeToleranceVoxels * dx;
    for (size_t f = 0; f < count; ++f) {
        const double excess = floors[f].z + m_depth[f] - std::max(floors[f].z, limit[f]);
        if (!(excess > tolerance)) continue;
        m_depth[f] -= excess;
        releases.push_back({origin[f], excess * dx * dx, int64_t(f)});
    }
}

void ExposureSnow::spread_piles(std::vector<Release>& releases)
{
    // Snow that slid together stands in piles steeper than theta_AOR allows: let every top that
    // rises more than max_slope above a neighbour's shed half its largest excess, shared by the
    // excesses (Jacobi sweeps over the floors that changed, so the result is order-free).
    const FloorSet& floors = *m_floors;
    const size_t count = floors.size();
    const double dx = m_settings.voxel_size_m;
    const double tolerance = kSlopeToleranceVoxels * dx;
    using Excess = std::array<double, FloorSet::kNeighbours>;
    // Each neighbour's excess e, and the room r it has below its ceiling (infinite off the pairs).
    const auto excesses = [&](size_t f, Excess& e, Excess& room) {
        const double top = floors[f].z + m_depth[f];
        double largest = 0.0;
        for (int n = 0; n < FloorSet::kNeighbours; ++n) {
            e[n] = 0.0;
            room[n] = kInf;
            const int64_t g = floors.neighbour(f, n);
            if (g >= 0 && floors[size_t(g)].receives) {
                const double other = floors[size_t(g)].z + m_depth[size_t(g)];
                room[n] = std::max(0.0, floors[size_t(g)].ceiling - other);
                if (room[n] > tolerance) e[n] = top - other - m_max_slope * floors.distance(n);
            } else {
                const FreeEdge edge = free_edge(floors, m_depth, m_max_slope, f, n);
                if (edge.applies) e[n] = top - edge.top_limit;
            }
            largest = std::max(largest, e[n]);
        }
        return largest;
    };

    std::vector<size_t> active;
    for (size_t f = 0; f < count; ++f)
        if (floors[f].receives && m_depth[f] > 0.0) active.push_back(f);
    std::vector<Excess> shed;
    std::vector<uint8_t> touched(count, 0);
    for (int iteration = 0; iteration < kMaxPileIterations && !active.empty(); ++iteration) {
        shed.assign(active.size(), Excess{});
        tbb::parallel_for(tbb::blocked_range<size_t>(0, active.size(), 256), [&](const auto& r) {
            Excess e, room;
            for (size_t a = r.begin(); a < r.end(); ++a) {
                const size_t f = active[a];
                const double largest = excesses(f, e, room);
                if (!(largest > tolerance)) continue;
                const double total = std::min(m_depth[f], 0.5 * largest);
                double positive = 0.0;
                for (double x : e) positive += std::max(0.0, x);
                for (int n = 0; n < FloorSet::kNeighbours; ++n)
                    shed[a][n] = std::min(room[n], total * std::max(0.0, e[n]) / positive);
            }
        });
        std::vector<size_t> next;
        const auto mark = [&](size_t f) {
            if (!touched[f]) {
                touched[f] = 1;
                next.push_back(f);
            }
        };
        for (size_t a = 0; a < active.size(); ++a) {
            const size_t f = active[a];
            for (int n = 0; n < FloorSet::kNeighbours; ++n) {
                const double v = shed[a][n];
                if (!(v > 0.0)) continue;
                m_depth[f] -= v;
                mark(f);
                const int64_t g = floors.neighbour(f, n);
                if (g >= 0 && floors[size_t(g)].receives) {
                    m_depth[size_t(g)] += v;
                    mark(size_t(g));
                } else {
                    releases.push_back({free_edge(floors, m_depth, m_max_slope, f, n).release_floor, v * dx * dx,
                                        int64_t(f)});
                }
            }
        }
        // Neighbours of what changed may now shed too.
        const size_t changed = next.size();
        for (size_t k = 0; k < changed; ++k)
            for (int n = 0; n < FloorSet::kNeighbours; ++n) {
                const int64_t g = floors.neighbour(next[k], n);
                if (g >= 0 && floors[size_t(g)].receives) mark(size_t(g));
            }
        for (size_t f : next) touched[f] = 0;
        std::sort(next.begin(), next.end());
        active.clear();
        for (size_t f : next)
            if (m_depth[f] > 0.0) active.push_back(f);
    }
    double worst = 0.0;
    Excess e, room;
    for (size_t f = 0; f < count; ++f)
        if (floors[f].receives && m_depth[f] > 0.0) worst = std::max(worst, excesses(f, e, room));
    m_totals.slope_excess_m = worst;
}

} // namespace snowpipe
