#include "floors.h"

#include <openvdb/tools/Composite.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>

namespace snowpipe {

const std::array<std::array<int, 2>, FloorSet::kNeighbours> FloorSet::kOffsets{{
    {1, 0}, {-1, 0}, {0, 1}, {0, -1}, {1, 1}, {-1, -1}, {1, -1}, {-1, 1}}};

namespace {
/// Snow thinner than this share of a voxel is left out of phi_dynamic: the grid cannot show it.
constexpr double kVisibleDepthVoxels = 0.01;
/// How far under a snowy floor, inside its solid, phi_dynamic measures to the snow's top: the
/// voxel that the trilinear interpolation of the floor's cell reads below it.
constexpr double kUnderFloorVoxels = 1.0;
/// phi_static within this of the vertical distance to the floor: the floor is the nearest surface.
constexpr double kFloorNearestVoxels = 0.05;
/// The slope factor of a snow top's vertical distance never drops below this (a 78 degree top).
constexpr double kMinSlopeFactor = 0.2;
} // namespace

FloorSet::FloorSet(const openvdb::FloatGrid& phi_static, double angle_of_repose_deg, const ReceiveTest& receives)
    : m_dx(phi_static.voxelSize()[0])
{
    openvdb::tree::LeafManager<const openvdb::FloatTree> leaves(phi_static.tree());
    std::vector<std::vector<Floor>> found(leaves.leafCount());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, leaves.leafCount(), 8), [&](const auto& r) {
        auto acc = phi_static.getConstAccessor();
        const LevelSetSampler sampler(phi_static);
        for (size_t l = r.begin(); l < r.end(); ++l) {
            for (auto it = leaves.leaf(l).cbeginValueOn(); it; ++it) {
                const float below = *it;
                if (below > 0.0f) continue;
                const openvdb::Coord c = it.getCoord();
                const float above = acc.getValue(c.offsetBy(0, 0, 1));
                if (!(above > 0.0f)) continue;
                Floor f;
                f.i = c.x();
                f.j = c.y();
                f.z = (c.z() + double(below) / double(below - above)) * m_dx;
                const openvdb::Vec3d x(f.i * m_dx, f.j * m_dx, f.z);
                f.normal = sampler.normal(x);
                f.stable = f.normal[2] >= kMinFloorNz && surface_angle_deg(f.normal) >= angle_of_repose_deg;
                f.receives = f.normal[2] > 0.0 && receives(x);
                found[l].push_back(f);
            }
        }
    });
    for (auto& list : found) m_floors.insert(m_floors.end(), list.begin(), list.end());
    std::sort(m_floors.begin(), m_floors.end(), [](const Floor& a, const Floor& b) {
        return a.i != b.i ? a.i < b.i : a.j != b.j ? a.j < b.j : a.z < b.z;
    });
    if (m_floors.empty()) return;
    int32_t i1 = m_floors.back().i, j1 = m_floors.front().j;
    m_i0 = m_floors.front().i;
    m_j0 = j1;
    for (const Floor& f : m_floors) {
        m_j0 = std::min(m_j0, f.j);
        j1 = std::max(j1, f.j);
    }
    m_ni = i1 - m_i0 + 1;
    m_nj = j1 - m_j0 + 1;
    m_column_start.assign(size_t(m_ni) * m_nj + 1, 0);
    for (const Floor& f : m_floors) ++m_column_start[size_t(f.i - m_i0) * m_nj + (f.j - m_j0) + 1];
    for (size_t c = 1; c < m_column_start.size(); ++c) m_column_start[c] += m_column_start[c - 1];
    // A floor's ceiling: the underside of the solid whose top is the next floor up its column
    // (none above the column's top floor), where phi turns inside again.
    tbb::parallel_for(tbb::blocked_range<size_t>(0, m_floors.size(), 1024), [&](const auto& r) {
        auto acc = phi_static.getConstAccessor();
        for (size_t f = r.begin(); f < r.end(); ++f) {
            Floor& floor = m_floors[f];
            floor.ceiling = std::numeric_limits<double>::infinity();
            if (f + 1 == m_floors.size() || m_floors[f + 1].i != floor.i || m_floors[f + 1].j != floor.j) continue;
            const int k_top = int(std::floor(m_floors[f + 1].z / m_dx));
            openvdb::Coord c(floor.i, floor.j, int(std::floor(floor.z / m_dx)) + 1);
            float previous = acc.getValue(c);
            for (; c.z() < k_top; ++c.z()) {
                const float value = acc.getValue(c.offsetBy(0, 0, 1));
                if (previous > 0.0f && value <= 0.0f) {
                    floor.ceiling = (c.z() + double(previous) / double(previous - value)) * m_dx;
                    break;
                }
                previous = value;
            }
            if (!std::isfinite(floor.ceiling)) floor.ceiling = m_floors[f + 1].z;
        }
    });
    link_neighbours();
}

openvdb::Vec3d FloorSet::point(size_t f) const
{
    const Floor& floor = m_floors[f];
    return openvdb::Vec3d(floor.i * m_dx, floor.j * m_dx, floor.z);
}

std::pair<size_t, size_t> FloorSet::column(int i, int j) const
{
    if (i < m_i0 || j < m_j0 || i >= m_i0 + m_ni || j >= m_j0 + m_nj) return {0, 0};
    const size_t c = size_t(i - m_i0) * m_nj + (j - m_j0);
    return {m_column_start[c], m_column_start[c + 1]};
}

int64_t FloorSet::below(int i, int j, double z) const
{
    const auto [first, last] = column(i, j);
    for (size_t f = last; f > first; --f)
        if (m_floors[f - 1].z <= z + 0.5 * m_dx) return int64_t(f - 1);
    return -1;
}

void FloorSet::link_neighbours()
{
    m_neighbour.assign(m_floors.size() * kNeighbours, -1);
    m_link.assign(m_floors.size() * kNeighbours, FloorLink::none);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, m_floors.size(), 1024), [&](const auto& r) {
        for (size_t f = r.begin(); f < r.end(); ++f) {
            const Floor& floor = m_floors[f];
            for (int n = 0; n < kNeighbours; ++n) {
                const auto [first, last] = column(floor.i + kOffsets[n][0], floor.j + kOffsets[n][1]);
                if (first == last) continue;  // FloorLink::none
                size_t nearest = first;
                for (size_t g = first + 1; g < last; ++g)
                    if (std::abs(m_floors[g].z - floor.z) < std::abs(m_floors[nearest].z - floor.z)) nearest = g;
                const double rise = m_floors[nearest].z - floor.z;
                const double limit = kConnectSlope * distance(n) + 0.5 * m_dx;
                FloorLink& link = m_link[f * kNeighbours + n];
                if (std::abs(rise) <= limit) {
                    link = FloorLink::connected;
                    m_neighbour[f * kNeighbours + n] = int64_t(nearest);
                } else if (rise < 0.0 && m_floors[nearest].ceiling >= floor.z - 0.5 * m_dx) {
                    link = FloorLink::drop;
                } else {
                    // Higher, or lower but under a solid that reaches this floor's height: the
                    // solid goes on beside this floor, as a wall does.
                    link = FloorLink::step_up;
                }
            }
        }
    });
}

// --- phi_dynamic from the depth on the floors ----------------------------------------------

namespace {
/// Signed vertical distance from height z to the snow column [bottom, top], scaled by the
/// top's slope factor where z is above it (outside: > 0).
double column_distance(double z, double bottom, double top, double slope_factor)
{
    if (z >= top) return (z - top) * slope_factor;
    if (z <= bottom) return bottom - z;
    return -std::min((top - z) * slope_factor, z - bottom);
}
} // namespace

openvdb::FloatGrid::Ptr snow_covered_surface(const openvdb::FloatGrid& phi_static, const FloorSet& floors,
                                            const std::vector<double>& depth_m, int half_width_voxels,
                                            openvdb::MaskGrid& changed)
{
    const double dx = floors.voxel_size();
    const float band = static_cast<float>(half_width_voxels * dx);
    const size_t count = floors.size();
    const auto top = [&](size_t f) { return floors[f].z + depth_m[f]; };
    const auto bottom = [&](size_t f) { return floors[f].z - 0.5 * dx; };  // inside the solid
    const auto has_snow = [&](size_t f) { return depth_m[f] > kVisibleDepthVoxels * dx; };

    // Each snowy floor's slope factor 1/sqrt(1 + |grad top|^2), from the tops of its face neighbours.
    std::vector<double> slope_factor(count, 1.0);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, count, 1024), [&](const auto& r) {
        for (size_t f = r.begin(); f < r.end(); ++f) {
            if (!has_snow(f)) continue;
            double grad2 = 0.0;
            for (int axis = 0; axis < 2; ++axis) {
                const int64_t up = floors.neighbour(f, 2 * axis), down = floors.neighbour(f, 2 * axis + 1);
                const double t_up = up >= 0 ? top(size_t(up)) : top(f);
                const double t_down = down >= 0 ? top(size_t(down)) : top(f);
                const double span = (up >= 0 ? dx : 0.0) + (down >= 0 ? dx : 0.0);
                if (span > 0.0) grad2 += std::pow((t_up - t_down) / span, 2);
            }
            slope_factor[f] = std::max(kMinSlopeFactor, 1.0 / std::sqrt(1.0 + grad2));
        }
    });

    // The snow alone, as its own level set, with every value (band, interior, outside) from the
    // columns themselves: no flood fill (phi_static's tiles come from winding numbers, and a
    // flood fill across a snow column's unbanded sides would leak its sign). A voxel's value is
    // its own column's distance, or, beside a taller neighbouring column, the gap to that
    // column's snow; over a free edge that snow's side stands flush with the solid under it
    // (phi_static here, just below the neighbour's floor): a cap ends where its roof does, not
    // half a voxel out in the air.
    const auto value_at = [&](const openvdb::Coord& c, const LevelSetSampler& solid) {
        const double z = c.z() * dx;
        const auto [first, last] = floors.column(c.x(), c.y());
        double value = std::numeric_limits<double>::infinity();
        for (size_t f = first; f < last; ++f) {
            if (!has_snow(f)) continue;
            value = std::min(value, column_distance(z, bottom(f), top(f), slope_factor[f]));
            // Inside the solid just under a snowy floor, the union with phi_static takes the
            // nearer of the two surfaces, the floor's, and a layer thinner than a voxel then
            // interpolates to a fraction of its depth: there the distance is to the snow's top.
            // Only where the floor is the solid's nearest surface: beside the solid's side the
            // side is nearer, and the union has it right.
            if (z <= floors[f].z && z > floors[f].z - kUnderFloorVoxels * dx &&
                solid.value(openvdb::Vec3d(c.x() * dx, c.y() * dx, z)) <= z - floors[f].z + kFloorNearestVoxels * dx)
                value = std::min(value, (z - top(f)) * slope_factor[f]);
        }
        if (value <= 0.0) return value;
        for (int n = 0; n < 4; ++n) {
            const auto [g0, g1] = floors.column(c.x() + FloorSet::kOffsets[n][0], c.y() + FloorSet::kOffsets[n][1]);
            for (size_t g = g0; g < g1; ++g) {
                if (!has_snow(g)) continue;
                const double dz = std::max({0.0, z - top(g), bottom(g) - z});
                // The gap is at least dz: a neighbour that cannot bring the value under both
                // what it is and the band (beyond which every value is the band) changes nothing.
                if (dz >= std::min(value, double(band))) continue;
                // In the air beside the solid under the neighbour's snow: the gap to that solid's
                // side; beside more of its own solid: the gap between the two columns.
                const double beside = solid.value(openvdb::Vec3d(c.x() * dx, c.y() * dx, bottom(g)));
                const double gap = beside > 0.0 ? std::max(0.05 * dx, beside) : 0.5 * dx;
                value = std::min(value, std::sqrt(gap * gap + dz * dz));
            }
        }
        return value;
    };
    // Every leaf-sized block within a band of some snow column (or beside one).
    constexpr int kLeaf = openvdb::FloatTree::LeafNodeType::DIM;
    std::vector<openvdb::Coord> blocks;
    for (size_t f = 0; f < count; ++f) {
        if (!has_snow(f)) continue;
        const int k_lo = int(std::floor((bottom(f) - band) / dx)), k_hi = int(std::ceil((top(f) + band / slope_factor[f]) / dx));
        for (int n = -1; n < 4; ++n) {
            const int i = floors[f].i + (n < 0 ? 0 : FloorSet::kOffsets[n][0]);
            const int j = floors[f].j + (n < 0 ? 0 : FloorSet::kOffsets[n][1]);
            for (int k = k_lo & ~(kLeaf - 1); k <= k_hi; k += kLeaf)
                blocks.emplace_back(i & ~(kLeaf - 1), j & ~(kLeaf - 1), k);
        }
    }
    std::sort(blocks.begin(), blocks.end());
    blocks.erase(std::unique(blocks.begin(), blocks.end()), blocks.end());
    // A block deeper than the band inside the snow of each of its columns is an inside tile;
    // any other block is a leaf of exact values, active within the band.
    using Leaf = openvdb::FloatTree::LeafNodeType;
    std::vector<std::unique_ptr<Leaf>> made(blocks.size());
    std::vector<uint8_t> interior(blocks.size(), 0);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, blocks.size(), 16), [&](const auto& r) {
        const LevelSetSampler solid(phi_static);
        for (size_t b = r.begin(); b < r.end(); ++b) {
            const openvdb::Coord& o = blocks[b];
            const double z_lo = o.z() * dx, z_hi = (o.z() + kLeaf - 1) * dx;
            bool deep = true;
            for (int a = 0; a < kLeaf && deep; ++a) {
                for (int c = 0; c < kLeaf && deep; ++c) {
                    const auto [first, last] = floors.column(o.x() + a, o.y() + c);
                    bool covered = false;
                    for (size_t f = first; f < last && !covered; ++f)
                        covered = has_snow(f) && bottom(f) + band <= z_lo && top(f) - band / slope_factor[f] >= z_hi;
                    deep = covered;
                }
            }
            if (deep) {
                interior[b] = 1;
                continue;
            }
            auto leaf = std::make_unique<Leaf>(o, band, false);
            bool any = false;
            for (openvdb::Index pos = 0; pos < Leaf::SIZE; ++pos) {
                const double value = value_at(leaf->offsetToGlobalCoord(pos), solid);
                if (std::abs(value) < band) {
                    leaf->setValueOn(pos, float(value));
                    any = true;
                } else {
                    leaf->setValueOnly(pos, value < 0.0 ? -band : band);
                    any = any || value < 0.0;
                }
            }
            if (any) made[b] = std::move(leaf);
        }
    });
    openvdb::FloatGrid::Ptr snow = openvdb::FloatGrid::create(band);
    snow->setTransform(phi_static.transform().copy());
    snow->setGridClass(openvdb::GRID_LEVEL_SET);
    for (size_t b = 0; b < blocks.size(); ++b) {
        if (interior[b]) snow->tree().addTile(1, blocks[b], -band, false);
        else if (made[b]) snow->tree().addLeaf(made[b].release());
    }

    openvdb::FloatGrid::Ptr phi = phi_static.deepCopy();
    openvdb::tools::csgUnion(*phi, *snow, /*prune=*/true);
    // What the snow changed: the voxels where phi_dynamic now differs from phi_static.
    openvdb::tree::LeafManager<const openvdb::FloatTree> leaves(phi->tree());
    std::vector<openvdb::util::NodeMask<3>> touched(leaves.leafCount());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, leaves.leafCount(), 8), [&](const auto& r) {
        auto solid = phi_static.getConstAccessor();
        for (size_t l = r.begin(); l < r.end(); ++l)
            for (auto it = leaves.leaf(l).cbeginValueOn(); it; ++it)
                if (*it < solid.getValue(it.getCoord())) touched[l].setOn(it.pos());
    });
    for (size_t l = 0; l < leaves.leafCount(); ++l)
        if (!touched[l].isOff()) changed.tree().touchLeaf(leaves.leaf(l).origin())->getValueMask() |= touched[l];
    phi->setName("surface");
    return phi;
}

} // namespace snowpipe
