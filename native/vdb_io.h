/// @file vdb_io.h
/// @brief Writing and reading the published .vdb files, in the stage's own units and axes.
#pragma once

#include <openvdb/openvdb.h>

#include <map>
#include <string>
#include <vector>

namespace snowpipe {

class FluidSolver;

/// Write @a grids to @a path (the caller renames it into place). Each grid is written in stage
/// space: its transform is post-multiplied by @a sim_to_stage (4x4, column-vector convention,
/// metres Z-up -> stage units and axes) and level set values are multiplied by @a value_scale
/// (1 / metersPerUnit) so distances stay consistent with the stage's units. File metadata holds
/// @a metadata as strings. @a stage_grids (already in stage space, e.g. stage_wind_grid) are
/// written after them. With @a half_float the float grids are stored as 16-bit halves (about
/// three significant digits: a thousandth of a voxel across a three-voxel band); checkpoints
/// keep full floats. @throw openvdb::IoError when the file cannot be written.
void write_vdb(const std::string& path, const std::vector<openvdb::FloatGrid::ConstPtr>& grids,
               const std::map<std::string, std::string>& metadata,
               const openvdb::Mat4d& sim_to_stage, double value_scale,
               const openvdb::GridPtrVec& stage_grids = {}, bool half_float = false);

/// The cell-centred wind of @a fluid as a Vec3f grid named "wind" in stage space: voxel
/// (i, j, k) is cell (i, j, k) (centre origin + h (i + 1/2, j + 1/2, k + 1/2) in the sim frame),
/// the transform is post-multiplied by @a sim_to_stage (as in write_vdb) and each velocity is
/// mapped by its 3x3 part, so values are stage units per second in the stage's axes. Solid
/// cells hold zero and are inactive, so a reader sees where the snow and scene block the air.
openvdb::Vec3fGrid::Ptr stage_wind_grid(const FluidSolver& fluid, const openvdb::Mat4d& sim_to_stage);

/// Read the float grid @a name from @a path, undoing write_vdb's stage mapping so the grid is
/// back in the sim frame with transform @a sim_transform. @throw openvdb::IoError, KeyError.
openvdb::FloatGrid::Ptr read_vdb_grid(const std::string& path, const std::string& name,
                                      const openvdb::math::Transform& sim_transform,
                                      double value_scale);

/// File-level metadata of @a path as strings.
std::map<std::string, std::string> read_vdb_metadata(const std::string& path);

/// Names of the grids in @a path.
std::vector<std::string> vdb_grid_names(const std::string& path);

} // namespace snowpipe
