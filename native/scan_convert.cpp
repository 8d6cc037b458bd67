#include "scan_convert.h"

#include "detail/winding_number.h"
#include "levelset.h"

#include <openvdb/tools/MeshToVolume.h>
#include <openvdb/tools/SignedFloodFill.h>
#include <openvdb/tree/LeafManager.h>

#include <tbb/parallel_for.h>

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
    size_t count = 0;
};

Components connected_components(const std::vector<Vec3d>& points, const std::vector<Vec3I>& tris,
                                double weld_tolerance)
{
    // Weld by quantized position so unwelded seams (duplicate vertices) join their component.
    std::vector<uint32_t> welded(points.size());
    std::unordered_map<uint64_t, uint32_t> cell_to_vertex;
    cell_to_vertex.reserve(points.size());
    for (size_t i = 0; i < points.size(); ++i) {
        const auto q = [&](int a) { return static_cast<int64_t>(std::llround(points[i][a] / weld_tolerance)); };
        const uint64_t key = (uint64_t(q(0)) * 73856093ULL) ^ (uint64_t(q(1)) * 19349663ULL) ^
                             (uint64_t(q(2)) * 83492791ULL);
        auto [it, inserted] = cell_to_vertex.emplace(key, static_cast<uint32_t>(i));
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

// Unsigned distance (exact within the band) to a subset of triangles, in index space as
// MeshToVolume expects; the closest-primitive grid maps back to the caller's triangle indices.
Field unsigned_distance(const std::vector<Vec3d>& points, const std::vector<Vec3I>& tris,
                        const std::vector<uint32_t>& subset, const openvdb::math::Transform& xform,
                        float band_voxels)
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
        openvdb::tools::UNSIGNED_DISTANCE_FIELD, field.closest.get());
    for (auto it = field.closest->tree().beginValueOn(); it; ++it)
        if (*it >= 0) it.setValue(static_cast<int32_t>(subset[*it]));
    return field;
}

} // namespace

ScanConversion scan_convert(const std::vector<Vec3d>& points_m, const std::vector<Vec3I>& triangles,
                            double voxel_size_m, int half_width_voxels, double sheet_half_thickness_m)
{
    if (triangles.empty()) throw std::invalid_argument("scan_convert: the mesh has no triangles");
    for (const Vec3I& t : triangles)
        for (int k = 0; k < 3; ++k)
            if (t[k] >= points_m.size())
                throw std::invalid_argument("scan_convert: triangle index out of range");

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
    ScanConversion result;
    const double probe_offset = 0.05 * voxel_size_m;
    for (const auto& group : members) {
        detail::WindingNumber wn(points_m, triangles, group);
        const double c = closedness(wn, points_m, triangles, group, probe_offset);
        // Clearly closed (|c| near 1, holes and cracks allowed) or a sheet. An open dome sits
        // in between; treating it as a volume would make its concave side "inside", and the
        // flood fill would carry that sign out into the whole exterior.
        if (std::abs(c) > kVolumeClosedness) {
            auto& target = c > 0.0 ? volume_tris : flipped_tris;
            target.insert(target.end(), group.begin(), group.end());
            ++result.volume_components;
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
    if (!all_volume.empty()) {
        Field field = unsigned_distance(points_m, triangles, all_volume, *xform, float(half_width_voxels));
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
        Field field = unsigned_distance(points_m, triangles, sheet_tris, *xform,
                                        float(half_width_voxels + extra));
        const float thickness = static_cast<float>(sheet_half_thickness_m);
        for (auto it = field.distance->tree().beginValueOn(); it; ++it) it.setValue(*it - thickness);
        if (!phi) {
            phi = field.distance;
            closest = field.closest;
        } else {
            auto phi_acc = phi->getAccessor();
            auto closest_acc = closest->getAccessor();
            auto sheet_closest = field.closest->getConstAccessor();
            for (auto it = field.distance->tree().cbeginValueOn(); it; ++it) {
                const openvdb::Coord ijk = it.getCoord();
                if (*it < phi_acc.getValue(ijk)) {
                    phi_acc.setValue(ijk, *it);
                    closest_acc.setValue(ijk, sheet_closest.getValue(ijk));
                }
            }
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
