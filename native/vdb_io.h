/// @file vdb_io.h
/// @brief Writing and reading the published .vdb files, in the stage's own units and axes.
#pragma once

#include <openvdb/openvdb.h>

#include <map>
#include <string>
#include <vector>

namespace snowpipe {

/// Write @a grids to @a path (the caller renames it into place). Each grid is written in stage
/// space: its transform is post-multiplied by @a sim_to_stage (4x4, column-vector convention,
/// metres Z-up -> stage units and axes) and level set values are multiplied by @a value_scale
/// (1 / metersPerUnit) so distances stay consistent with the stage's units. File metadata holds
/// @a metadata as strings. @throw openvdb::IoError when the file cannot be written.
void write_vdb(const std::string& path, const std::vector<openvdb::FloatGrid::ConstPtr>& grids,
               const std::map<std::string, std::string>& metadata,
               const openvdb::Mat4d& sim_to_stage, double value_scale);

/// Write @a grids as they are to @a path with @a metadata (file-level strings): Blosc when the
/// library has it, else Zip, and a content-derived file UUID, so the same grids give the same
/// bytes. Both write_vdb and the fluid's wind writer end here. @throw openvdb::IoError
void write_grids(const std::string& path, const openvdb::GridPtrVec& grids,
                 const std::map<std::string, std::string>& metadata);

/// Read the float grid @a name from @a path, undoing write_vdb's stage mapping so the grid is
/// back in the sim frame with transform @a sim_transform. @throw openvdb::IoError, KeyError.
openvdb::FloatGrid::Ptr read_vdb_grid(const std::string& path, const std::string& name,
                                      const openvdb::math::Transform& sim_transform,
                                      double value_scale);

/// File-level metadata of @a path as strings.
std::map<std::string, std::string> read_vdb_metadata(const std::string& path);

/// Names of the grids in @a path.
std::vector<std::string> vdb_grid_names(const std::string& path);

/// A level set sphere (test helper for readers of our files).
openvdb::FloatGrid::Ptr make_sphere(double radius_m, double voxel_size_m, float half_width_voxels);

} // namespace snowpipe
