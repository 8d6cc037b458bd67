#include "vdb_io.h"

#include "fluid.h"

#include <openvdb/tools/ValueTransformer.h>


#include <cstdio>
#include <fstream>
#include <iterator>
#include <vector>

namespace snowpipe {

namespace {
// OpenVDB stamps every file with a random UUID (header bytes 21..56: magic, file version,
// library version, grid-offsets flag, then the UUID as 36 ASCII characters). Replace it with one
// derived from the file's content so that the same grids always give the same bytes: a resumed
// farm task must reproduce an uninterrupted run byte for byte.
constexpr std::streamoff kUuidOffset = 8 + 4 + 4 + 4 + 1;
constexpr size_t kUuidLength = 36;

void make_uuid_deterministic(const std::string& path)
{
    std::fstream file(path, std::ios::in | std::ios::out | std::ios::binary);
    std::vector<char> bytes((std::istreambuf_iterator<char>(file)), std::istreambuf_iterator<char>());
    if (bytes.size() < size_t(kUuidOffset) + kUuidLength) return;
    uint64_t h1 = 1469598103934665603ULL, h2 = 0x9E3779B97F4A7C15ULL;  // FNV-1a, two streams
    for (size_t i = size_t(kUuidOffset) + kUuidLength; i < bytes.size(); ++i) {
        h1 = (h1 ^ uint8_t(bytes[i])) * 1099511628211ULL;
        h2 = (h2 ^ uint8_t(bytes[i])) * 0x100000001B3ULL + 0x632BE59BD9B4E019ULL;
    }
    char uuid[kUuidLength + 1];
    std::snprintf(uuid, sizeof(uuid), "%08x-%04x-5%03x-%04x-%012llx", unsigned(h1 >> 32),
                  unsigned((h1 >> 16) & 0xffff), unsigned(h1 & 0xfff), unsigned((h2 >> 48) & 0x3fff) | 0x8000,
                  static_cast<unsigned long long>(h2 & 0xffffffffffffULL));
    file.clear();
    file.seekp(kUuidOffset);
    file.write(uuid, kUuidLength);
}

// Blosc when the library has it, else Zip, and a content-derived file UUID, so the same grids
// give the same bytes.
void write_grids(const std::string& path, const openvdb::GridPtrVec& grids,
                 const std::map<std::string, std::string>& metadata)
{
    openvdb::MetaMap file_meta;
    for (const auto& [key, value] : metadata) file_meta.insertMeta(key, openvdb::StringMetadata(value));
    openvdb::io::File file(path);
    file.setCompression(openvdb::io::COMPRESS_BLOSC | openvdb::io::COMPRESS_ACTIVE_MASK);
    if (!openvdb::io::Archive::hasBloscCompression())
        file.setCompression(openvdb::io::COMPRESS_ZIP | openvdb::io::COMPRESS_ACTIVE_MASK);
    file.write(grids, file_meta);
    file.close();
    make_uuid_deterministic(path);
}
} // namespace

void write_vdb(const std::string& path, const std::vector<openvdb::FloatGrid::ConstPtr>& grids,
               const std::map<std::string, std::string>& metadata,
               const openvdb::Mat4d& sim_to_stage, double value_scale,
               const openvdb::GridPtrVec& stage_grids, bool half_float)
{
    openvdb::GridPtrVec out;
    // OpenVDB maps row vectors (p' = p M), so the column-vector matrix goes in transposed.
    const openvdb::Mat4d row_major = sim_to_stage.transpose();
    const bool identity = sim_to_stage.eq(openvdb::Mat4d::identity());
    for (const auto& grid : grids) {
        openvdb::FloatGrid::Ptr copy;
        if (value_scale == 1.0) {
            // Shares the tree; only the copy's metadata and transform are new.
            copy = std::const_pointer_cast<openvdb::FloatGrid>(grid)->copy();
        } else {
            copy = grid->deepCopy();
            const float scale = static_cast<float>(value_scale);
            openvdb::tools::foreach(copy->beginValueAll(), [scale](const openvdb::FloatGrid::ValueAllIter& it) {
                it.setValue(*it * scale);
            });
            copy->tree().root().setBackground(grid->background() * scale, true);
        }
        if (!identity) {
            openvdb::math::Transform::Ptr xform = grid->transform().copy();
            xform->postMult(row_major);
            copy->setTransform(xform);
        }
        copy->setSaveFloatAsHalf(half_float);
        out.push_back(copy);
    }
    out.insert(out.end(), stage_grids.begin(), stage_grids.end());
    write_grids(path, out, metadata);
}

openvdb::Vec3fGrid::Ptr stage_wind_grid(const FluidSolver& fluid, const openvdb::Mat4d& sim_to_stage)
{
    const openvdb::Mat3d linear = sim_to_stage.getMat3();
    const auto n = fluid.dims();
    const double h = fluid.cell_size();
    const std::vector<uint8_t>& solid = fluid.solid_mask();
    auto grid = openvdb::Vec3fGrid::create(openvdb::Vec3f(0.0f));
    auto xform = openvdb::math::Transform::createLinearTransform(h);
    xform->postTranslate(fluid.origin() + openvdb::Vec3d(0.5 * h));
    xform->postMult(sim_to_stage.transpose());  // OpenVDB maps row vectors
    grid->setTransform(xform);
    grid->setName("wind");
    grid->setGridClass(openvdb::GRID_UNKNOWN);
    grid->setVectorType(openvdb::VEC_INVARIANT);
    grid->insertMeta("snowpipe:units", openvdb::StringMetadata("stage units per second, stage axes"));
    auto acc = grid->getAccessor();
    size_t c = 0;
    for (int i = 0; i < n[0]; ++i)
        for (int j = 0; j < n[1]; ++j)
            for (int k = 0; k < n[2]; ++k, ++c) {
                if (solid[c]) continue;
                const openvdb::Vec3d v = linear * fluid.cell_velocity(i, j, k);
                acc.setValue(openvdb::Coord(i, j, k), openvdb::Vec3f(float(v[0]), float(v[1]), float(v[2])));
            }
    return grid;
}

openvdb::FloatGrid::Ptr read_vdb_grid(const std::string& path, const std::string& name,
                                      const openvdb::math::Transform& sim_transform,
                                      double value_scale)
{
    openvdb::io::File file(path);
    file.open(false);
    openvdb::GridBase::Ptr base = file.readGrid(name);
    file.close();
    openvdb::FloatGrid::Ptr grid = openvdb::gridPtrCast<openvdb::FloatGrid>(base);
    if (!grid) throw openvdb::TypeError("grid '" + name + "' in " + path + " is not a float grid");
    if (value_scale != 1.0) {
        const float inverse = static_cast<float>(1.0 / value_scale);
        for (auto it = grid->tree().beginValueAll(); it; ++it) it.setValue(*it * inverse);
        grid->tree().root().setBackground(grid->background() * inverse, true);
    }
    grid->setTransform(sim_transform.copy());
    return grid;
}

std::map<std::string, std::string> read_vdb_metadata(const std::string& path)
{
    openvdb::io::File file(path);
    file.open(false);
    openvdb::MetaMap::Ptr meta = file.getMetadata();
    file.close();
    std::map<std::string, std::string> result;
    for (auto it = meta->beginMeta(); it != meta->endMeta(); ++it) result[it->first] = it->second->str();
    return result;
}

std::vector<std::string> vdb_grid_names(const std::string& path)
{
    openvdb::io::File file(path);
    file.open(false);
    std::vector<std::string> names;
    for (auto it = file.beginName(); it != file.endName(); ++it) names.push_back(it.gridName());
    file.close();
    return names;
}

} // namespace snowpipe
