#include "scan_convert.h"

#include "detail/winding_number.h"
#include "levelset.h"

#include <openvdb/tools/MeshToVolume.h>
#include <openvdb/tools/SignedFloodFill.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <unordered_map>

namespace snowpipe {

namespace {

constexpr double kVolumeClosedness = 0.75;

using openvdb::Vec3d;
using openvdb::Vec3I;

// Union-find over welded vertices; components of a triangle soup.
struct Components {
    std::vector<uint32_t> of_triangle;
    std::vector<uint32_t> welded;  // each point's representative among coincident points
    size_t count = 0;
};

struct Cell {
    int64_t x, y, z;
    bool operator==(const Cell& o) const { return x == o.x && y == o.y && z == o.z; }
};

struct CellHash {
    size_t operator()(const Cell& c) const
    {
        uint64_t h = 1469598103934665603ULL;  // FNV-1a over the three coordinates' bytes
        for (const int64_t v : {c.x, c.y, c.z})
            for (int byte = 0; byte < 8; ++byte) h = (h ^ ((uint64_t(v) >> (8 * byte)) & 0xffu)) * 1099511628211ULL;
        return size_t(h);
    }
};

Components connected_components(const std::vector<Vec3d>& points, const std::vector<Vec3I>& tris,
                                double weld_tolerance)
{
    // Weld by quantized position so unwelded seams (duplicate vertices) join their component.
    // The map compares whole cells: a hash of the cell alone welded the eight corners of a box
    // centred on the origin into two points (their +-q products XOR to two values).
    std::vector<uint32_t> welded(points.size());
    std::unordered_map<Cell, uint32_t, CellHash> cell_to_vertex;
    cell_to_vertex.reserve(points.size());
    for (size_t i = 0; i < points.size(); ++i) {
        const auto q = [&](int a) { return static_cast<int64_t>(std::llround(points[i][a] / weld_tolerance)); };
        auto [it, inserted] = cell_to_vertex.emplace(Cell{q(0), q(1), q(2)}, static_cast<uint32_t>(i));
        welded[i] = inserted ? static_cast<uint32_t>(i) : it->second;
    }
    std::vector<uint32_t> parent(points.size());
    std::iota(parent.begin(), parent.end(), 0u);
    auto find = [&](uint32_t x) {
        while (parent[x] != x) x = parent[x] = parent[parent[x]];
        return x;
    };
    for (const Vec3I& t : tris) {
        const uint32_t a = find(welded[t[0]]), b = find(welded[t[1]]), c = find(welded[t[2]]);
        parent[b] = a;
        parent[find(c)] = a;
    }
    Components result;
    result.of_triangle.resize(tris.size());
    std::unordered_map<uint32_t, uint32_t> root_to_component;
    for (size_t i = 0; i < tris.size(); ++i) {
        const uint32_t root = find(welded[tris[i][0]]);
        auto [it, inserted] = root_to_component.emplace(root, static_cast<uint32_t>(result.count));
        if (inserted) ++result.count;
        result.of_triangle[i] = it->second;
    }
    result.welded = std::move(welded);
    return result;
}

// Every edge of the (welded) triangles shared by exactly two of them, in opposite directions,
// and no triangle degenerate: a closed, consistently oriented surface, whose inside OpenVDB's
// signed meshToVolume finds on its own (it needs a closed surface, not normals or a manifold).
bool is_closed(const std::vector<Vec3I>& tris, const std::vector<uint32_t>& members,
               const std::vector<uint32_t>& welded)
{
    std::unordered_map<uint64_t, int> balance;  // +1 per a->b with a < b, -1 per b->a
    std::unordered_map<uint64_t, int> uses;
    balance.reserve(3 * members.size());
    uses.reserve(3 * members.size());
    for (uint32_t t : members) {
        const uint32_t v[3] = {welded[tris[t][0]], welded[tris[t][1]], welded[tris[t][2]]};
        if (v[0] == v[1] || v[1] == v[2] || v[2] == v[0]) return false;
        for (int e = 0; e < 3; ++e) {
            const uint32_t a = v[e], b = v[(e + 1) % 3];
            const uint64_t key = (uint64_t(std::min(a, b)) << 32) | std::max(a, b);
            balance[key] += a < b ? 1 : -1;
            ++uses[key];
        }
    }
    for (const auto& [key, count] : uses)
        if (count != 2 || balance[key] != 0) return false;
    return true;
}

// A closed component whose triangles disagree on their winding (a face flipped in a DCC export)
// reads to the winding number as an open shell, and would collide as a hollow sheet. When every
// welded edge is shared by exactly two triangles, the winding the neighbours agree on is
// unambiguous: walk the edges from a seed, turning each triangle to cross its shared edges
// against its neighbour, and keep the assignment that turns fewer triangles. Returns the
// triangles turned (none for an open, non-manifold or non-orientable component).
std::vector<uint32_t> orient_consistently(std::vector<Vec3I>& tris, const std::vector<uint32_t>& members,
                                          const std::vector<uint32_t>& welded)
{
    // One entry per triangle side, sorted by edge: a closed manifold pairs them up, so the
    // side across an edge from entry k is entry k ^ 1.
    struct Side { uint64_t edge; uint32_t slot; int8_t corner, forward; };  // forward: runs min -> max
    std::vector<Side> sides;
    sides.reserve(3 * members.size());
    for (uint32_t slot = 0; slot < members.size(); ++slot) {
        const Vec3I& t = tris[members[slot]];
        const uint32_t v[3] = {welded[t[0]], welded[t[1]], welded[t[2]]};
        if (v[0] == v[1] || v[1] == v[2] || v[2] == v[0]) return {};
        for (int8_t e = 0; e < 3; ++e) {
            const uint32_t a = v[e], b = v[(e + 1) % 3];
            sides.push_back({(uint64_t(std::min(a, b)) << 32) | std::max(a, b), slot, e, int8_t(a < b ? 1 : -1)});
        }
    }
    std::sort(sides.begin(), sides.end(), [](const Side& x, const Side& y) {
        return x.edge != y.edge ? x.edge < y.edge : x.slot < y.slot;
    });
    bool consistent = true;
    for (size_t k = 0; k < sides.size(); k += 2) {
        const bool paired = k + 1 < sides.size() && sides[k + 1].edge == sides[k].edge &&
                            (k + 2 >= sides.size() || sides[k + 2].edge != sides[k].edge);
        if (!paired) return {};  // open or non-manifold: no winding is implied
        consistent = consistent && sides[k].forward != sides[k + 1].forward;
    }
    if (consistent) return {};
    std::vector<uint32_t> side_of(3 * members.size());
    for (uint32_t k = 0; k < sides.size(); ++k) side_of[3 * sides[k].slot + sides[k].corner] = k;
    std::vector<int8_t> sign(members.size(), 0);  // +1 keep, -1 turn, 0 not reached yet
    std::vector<uint32_t> queue;
    for (uint32_t seed = 0; seed < members.size(); ++seed) {
        if (sign[seed] != 0) continue;
        sign[seed] = 1;
        queue.assign(1, seed);
        while (!queue.empty()) {
            const uint32_t slot = queue.back();
            queue.pop_back();
            for (int e = 0; e < 3; ++e) {
                const uint32_t k = side_of[3 * slot + e];
                const Side& other = sides[k ^ 1u];
                const int8_t wanted = int8_t(-sides[k].forward * sign[slot] * other.forward);
                if (sign[other.slot] == 0) {
                    sign[other.slot] = wanted;
                    queue.push_back(other.slot);
                } else if (sign[other.slot] != wanted) {
                    return {};  // non-orientable (a Moebius-like surface): no winding agrees everywhere
                }
            }
        }
    }
    // Each edge-connected piece took its seed's winding; turn whichever set is smaller.
    const size_t marked = size_t(std::count(sign.begin(), sign.end(), int8_t(-1)));
    const int8_t turn = marked * 2 <= members.size() ? int8_t(-1) : int8_t(1);
    std::vector<uint32_t> result;
    for (uint32_t slot = 0; slot < members.size(); ++slot) {
        if (sign[slot] != turn) continue;
        Vec3I& t = tris[members[slot]];
        std::swap(t[1], t[2]);
        result.push_back(members[slot]);
    }
    return result;
}

// Mean of w(just inside) + w(just outside) over sample triangles: 1 for a surface that encloses
// volume (w jumps from 1 to 0), 0 for an open sheet (w jumps from 1/2 to -1/2), -1 when inverted.
double closedness(const detail::WindingNumber& wn, const std::vector<Vec3d>& points,
                  const std::vector<Vec3I>& tris, const std::vector<uint32_t>& members, double offset)
{
    const size_t samples = std::min<size_t>(members.size(), 48);
    double sum = 0.0, weight = 0.0;
    for (size_t s = 0; s < samples; ++s) {
        const Vec3I& t = tris[members[(s * members.size()) / samples]];
        const Vec3d a = points[t[0]], b = points[t[1]], c = points[t[2]];
        Vec3d n = (b - a).cross(c - a);
        const double area = 0.5 * n.length();
        if (area <= 0.0) continue;
        n.normalize();
        const Vec3d centre = (a + b + c) / 3.0;
        sum += area * (wn(centre - offset * n, 4.0) + wn(centre + offset * n, 4.0));
        weight += area;
    }
    return weight > 0.0 ? sum / weight : 0.0;
}

struct Field {
    openvdb::FloatGrid::Ptr distance;
    openvdb::Int32Grid::Ptr closest;
};

// Distance (exact within the band) to a subset of triangles, unsigned or signed by OpenVDB (for
// closed surfaces), in index space as MeshToVolume expects; the closest-primitive grid maps back
// to the caller's triangle indices.
Field distance_field(const std::vector<Vec3d>& points, const std::vector<Vec3I>& tris,
                     const std::vector<uint32_t>& subset, const openvdb::math::Transform& xform,
                     float band_voxels, bool signed_distance)
{
    std::vector<openvdb::Vec3s> index_points(points.size());
    for (size_t i = 0; i < points.size(); ++i)
        index_points[i] = openvdb::Vec3s(xform.worldToIndex(points[i]));
    std::vector<Vec3I> local(subset.size());
    for (size_t i = 0; i < subset.size(); ++i) local[i] = tris[subset[i]];
    openvdb::tools::QuadAndTriangleDataAdapter<openvdb::Vec3s, Vec3I> mesh(index_points, local);
    Field field;
    field.closest = openvdb::Int32Grid::create(-1);
    openvdb::util::NullInterrupter interrupter;
    field.distance = openvdb::tools::meshToVolume<openvdb::FloatGrid>(
        interrupter, mesh, xform, band_voxels, band_voxels,
        // Signed: keep the exact distances (OpenVDB's renormalization smooths them by up to half
        // a voxel, which the deposits' slopes feel); the sign is all that is wanted from it.
        signed_distance ? (openvdb::tools::DISABLE_RENORMALIZATION | openvdb::tools::DISABLE_INTERSECTING_VOXEL_REMOVAL) : openvdb::tools::UNSIGNED_DISTANCE_FIELD,
        field.closest.get());
    for (auto it = field.closest->tree().beginValueOn(); it; ++it)
        if (*it >= 0) it.setValue(static_cast<int32_t>(subset[*it]));
    return field;
}

/// Nothing when @a tree has a leaf at @a origin, else a new leaf filled with the tile there:
/// the leaf an accessor's setValue would create.
template <typename TreeT>
std::unique_ptr<typename TreeT::LeafNodeType> leaf_or_fill(const TreeT& tree, const openvdb::Coord& origin, bool& existed)
{
    using Leaf = typename TreeT::LeafNodeType;
    existed = tree.probeConstLeaf(origin) != nullptr;
    return existed ? nullptr : std::make_unique<Leaf>(origin, tree.getValue(origin), tree.isValueOn(origin));
}

// Where the sheet is closer than what phi holds, take its distance and closest triangle.
// Leaf by leaf in parallel (each sheet leaf meets one leaf of each grid); the leaves a voxel's
// write would create are built aside and added after, so the grids end as a serial pass leaves them.
void merge_closer(openvdb::FloatGrid& phi, openvdb::Int32Grid& closest,
                  const openvdb::FloatGrid& sheet, const openvdb::Int32Grid& sheet_closest)
{
    using FloatLeaf = openvdb::FloatTree::LeafNodeType;
    using IndexLeaf = openvdb::Int32Tree::LeafNodeType;
    openvdb::tree::LeafManager<const openvdb::FloatTree> sheet_leaves(sheet.tree());
    std::vector<std::unique_ptr<FloatLeaf>> new_phi(sheet_leaves.leafCount());
    std::vector<std::unique_ptr<IndexLeaf>> new_closest(sheet_leaves.leafCount());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, sheet_leaves.leafCount(), 8), [&](const auto& r) {
        auto sheet_index = sheet_closest.getConstAccessor();
        for (size_t l = r.begin(); l < r.end(); ++l) {
            const FloatLeaf& from = sheet_leaves.leaf(l);
            bool phi_existed = false, closest_existed = false;
            std::unique_ptr<FloatLeaf> phi_made = leaf_or_fill(phi.tree(), from.origin(), phi_existed);
            std::unique_ptr<IndexLeaf> closest_made = leaf_or_fill(closest.tree(), from.origin(), closest_existed);
            FloatLeaf* phi_leaf = phi_existed ? phi.tree().probeLeaf(from.origin()) : phi_made.get();
            IndexLeaf* closest_leaf = closest_existed ? closest.tree().probeLeaf(from.origin()) : closest_made.get();
            bool any = false;
            for (auto it = from.cbeginValueOn(); it; ++it) {
                if (!(*it < phi_leaf->getValue(it.pos()))) continue;
                phi_leaf->setValueOn(it.pos(), *it);
                closest_leaf->setValueOn(it.pos(), sheet_index.getValue(it.getCoord()));
                any = true;
            }
            if (any) {
                new_phi[l] = std::move(phi_made);
                new_closest[l] = std::move(closest_made);
            }
        }
    });
    for (size_t l = 0; l < sheet_leaves.leafCount(); ++l) {
        if (new_phi[l]) phi.tree().addLeaf(new_phi[l].release());
        if (new_closest[l]) closest.tree().addLeaf(new_closest[l].release());
    }
}

} // namespace

ScanConversion scan_convert(const std::vector<Vec3d>& points_m, const std::vector<Vec3I>& input_triangles,
                            double voxel_size_m, int half_width_voxels, double sheet_half_thickness_m)
{
    if (input_triangles.empty()) throw std::invalid_argument("scan_convert: the mesh has no triangles");
    for (const Vec3I& t : input_triangles)
        for (int k = 0; k < 3; ++k)
            if (t[k] >= points_m.size())
                throw std::invalid_argument("scan_convert: triangle index out of range");
    std::vector<Vec3I> triangles = input_triangles;  // a closed component's stray windings get turned

    const openvdb::math::Transform::Ptr xform = make_transform(voxel_size_m);
    const float background = static_cast<float>(half_width_voxels * voxel_size_m);

    Vec3d lo(std::numeric_limits<double>::max()), hi(-std::numeric_limits<double>::max());
    for (const Vec3d& p : points_m) {
        lo = openvdb::math::minComponent(lo, p);
        hi = openvdb::math::maxComponent(hi, p);
    }
    const double diagonal = (hi - lo).length();
    const Components components = connected_components(points_m, triangles, 1e-7 * diagonal + 1e-12);

    std::vector<std::vector<uint32_t>> members(components.count);
    for (size_t i = 0; i < triangles.size(); ++i) members[components.of_triangle[i]].push_back(uint32_t(i));

    // Classify each component; volumes keep their orientation (flipped if inverted).
    std::vector<uint32_t> volume_tris, flipped_tris, sheet_tris;
    bool volumes_closed = true;
    ScanConversion result;
    const double probe_offset = 0.05 * voxel_size_m;
    for (const auto& group : members) {
        const std::vector<uint32_t> turned = orient_consistently(triangles, group, components.welded);
        result.reoriented_triangles.insert(result.reoriented_triangles.end(), turned.begin(), turned.end());
        detail::WindingNumber wn(points_m, triangles, group);
        const double c = closedness(wn, points_m, triangles, group, probe_offset);
        // Clearly closed (|c| near 1, holes and cracks allowed) or a sheet. An open dome sits
        // in between; treating it as a volume would make its concave side "inside", and the
        // flood fill would carry that sign out into the whole exterior.
        if (std::abs(c) > kVolumeClosedness) {
            auto& target = c > 0.0 ? volume_tris : flipped_tris;
            target.insert(target.end(), group.begin(), group.end());
            ++result.volume_components;
            volumes_closed = volumes_closed && is_closed(triangles, group, components.welded);
        } else {
            sheet_tris.insert(sheet_tris.end(), group.begin(), group.end());
            ++result.sheet_components;
        }
    }

    openvdb::FloatGrid::Ptr phi;
    openvdb::Int32Grid::Ptr closest;
    std::vector<uint32_t> all_volume = volume_tris;
    all_volume.insert(all_volume.end(), flipped_tris.begin(), flipped_tris.end());
    const detail::WindingNumber wn_pos(points_m, triangles, volume_tris);
    const detail::WindingNumber wn_neg(points_m, triangles, flipped_tris, /*flip=*/true);
    if (!all_volume.empty() && volumes_closed) {
        // Closed surfaces: OpenVDB signs them itself, as the winding number would (1 inside a
        // closed surface, 0 outside), at a fraction of the cost of a winding number per voxel.
        Field field = distance_field(points_m, triangles, all_volume, *xform, float(half_width_voxels), true);
        phi = field.distance;
        closest = field.closest;
    } else if (!all_volume.empty()) {
        Field field = distance_field(points_m, triangles, all_volume, *xform, float(half_width_voxels), false);
        openvdb::tree::LeafManager<openvdb::FloatTree> leaves(field.distance->tree());
        tbb::parallel_for(leaves.leafRange(), [&](const auto& range) {
            for (auto leaf = range.begin(); leaf; ++leaf) {
                for (auto it = leaf->beginValueOn(); it; ++it) {
                    const Vec3d x = xform->indexToWorld(it.getCoord());
                    const double w = wn_pos(x) + (flipped_tris.empty() ? 0.0 : wn_neg(x));
                    if (w > 0.5) it.setValue(-*it);
                }
            }
        });
        // Fill the interior now so that sheet voxels merged below see the volumes' true sign.
        openvdb::tools::signedFloodFill(field.distance->tree());
        phi = field.distance;
        closest = field.closest;
    }
    if (!sheet_tris.empty()) {
        const int extra = static_cast<int>(std::ceil(sheet_half_thickness_m / voxel_size_m)) + 1;
        Field field = distance_field(points_m, triangles, sheet_tris, *xform,
                                     float(half_width_voxels + extra), false);
        const float thickness = static_cast<float>(sheet_half_thickness_m);
        for (auto it = field.distance->tree().beginValueOn(); it; ++it) it.setValue(*it - thickness);
        if (!phi) {
            phi = field.distance;
            closest = field.closest;
        } else {
            merge_closer(*phi, *closest, *field.distance, *field.closest);
        }
    }
    // Clamp to the band and let the sign of the band fill the interior.
    for (auto it = phi->tree().beginValueOn(); it; ++it)
        it.setValue(openvdb::math::Clamp(*it, -background, background));
    phi->tree().root().setBackground(background, /*updateChildNodes=*/true);
    openvdb::tools::signedFloodFill(phi->tree());
    // The flood fill carries the band's sign into the tiles beyond it, so one ambiguous band
    // voxel at a hole (winding number ~1/2) could turn the whole exterior "inside". The winding
    // number is defined everywhere, so ask it directly for every tile.
    if (!all_volume.empty()) {
        for (auto it = phi->tree().beginValueOff(); it; ++it) {
            if (it.isVoxelValue()) continue;
            const openvdb::CoordBBox box = it.getBoundingBox();
            const Vec3d centre = xform->indexToWorld(0.5 * (box.min().asVec3d() + box.max().asVec3d()));
            const double w = wn_pos(centre) + (flipped_tris.empty() ? 0.0 : wn_neg(centre));
            it.setValue(w > 0.5 ? -background : background);
        }
    }
    phi->setTransform(xform);
    phi->setGridClass(openvdb::GRID_LEVEL_SET);
    phi->setName("phi_static");
    closest->setTransform(xform);
    closest->setName("closest_triangle");
    result.phi_static = phi;
    result.closest_triangle = closest;
    return result;
}

} // namespace snowpipe
