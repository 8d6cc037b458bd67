#include "vdb_io.h"

#include <openvdb/tools/LevelSetSphere.h>

namespace snowpipe {

void write_vdb(const std::string& path, const std::vector<openvdb::FloatGrid::ConstPtr>& grids,
               const std::map<std::string, std::string>& metadata,
               const openvdb::Mat4d& sim_to_stage, double value_scale)
{
    openvdb::GridPtrVec out;
    // OpenVDB maps row vectors (p' = p M), so the column-vector matrix goes in transposed.
    const openvdb::Mat4d row_major = sim_to_stage.transpose();
    const bool identity = sim_to_stage.eq(openvdb::Mat4d::identity()) && value_scale == 1.0;
    for (const auto& grid : grids) {
        openvdb::FloatGrid::Ptr copy;
        if (identity) {
            // Shares the tree; only the copy's metadata and transform are new.
            copy = std::const_pointer_cast<openvdb::FloatGrid>(grid)->copy();
        } else {
            copy = grid->deepCopy();
            const float scale = static_cast<float>(value_scale);
            for (auto it = copy->tree().beginValueAll(); it; ++it) it.setValue(*it * scale);
            copy->tree().root().setBackground(grid->background() * scale, true);
            openvdb::math::Transform::Ptr xform = grid->transform().copy();
            xform->postMult(row_major);
            copy->setTransform(xform);
        }
        out.push_back(copy);
    }
    openvdb::MetaMap file_meta;
    for (const auto& [key, value] : metadata) file_meta.insertMeta(key, openvdb::StringMetadata(value));
    openvdb::io::File file(path);
    file.setCompression(openvdb::io::COMPRESS_BLOSC | openvdb::io::COMPRESS_ACTIVE_MASK);
    if (!openvdb::io::Archive::hasBloscCompression())
        file.setCompression(openvdb::io::COMPRESS_ZIP | openvdb::io::COMPRESS_ACTIVE_MASK);
    file.write(out, file_meta);
    file.close();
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

openvdb::FloatGrid::Ptr make_sphere(double radius_m, double voxel_size_m, float half_width_voxels)
{
    return openvdb::tools::createLevelSetSphere<openvdb::FloatGrid>(
        float(radius_m), openvdb::Vec3f(0.0f), float(voxel_size_m), half_width_voxels);
}

} // namespace snowpipe
