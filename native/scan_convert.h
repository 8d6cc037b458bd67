/// @file scan_convert.h
/// @brief Scan conversion of real-world triangle soups into phi_static (paper 3, [Mau03]).
///
/// Production meshes are rarely watertight. Each connected component (after welding coincident
/// vertices) is classified by its generalized winding number: components that enclose volume,
/// even with holes, cracks or a missing base, get their sign from the winding number; open sheets
/// (a one-quad ground plane, billboards) become thin solids a few voxels thick. When every
/// volume is closed (each welded edge shared by two triangles in opposite directions), OpenVDB's
/// signed meshToVolume signs them instead: the same inside, without a winding number per voxel.
/// A closed component with a few triangles wound against their neighbours is first made
/// consistent (the fewer triangles turned), so that one flipped face does not open it.
#pragma once

#include <openvdb/openvdb.h>

#include <cstdint>
#include <vector>

namespace snowpipe {

struct ScanConversion {
    openvdb::FloatGrid::Ptr phi_static;       ///< level set, metres, narrow band
    openvdb::Int32Grid::Ptr closest_triangle; ///< nearest input triangle per band voxel
    size_t volume_components = 0;             ///< components that enclose volume (signed)
    size_t sheet_components = 0;              ///< open components thickened into sheets
    /// Input triangles turned to wind as their neighbours do, in closed components where a few
    /// disagreed (a flipped face); ascending within each component.
    std::vector<uint32_t> reoriented_triangles;
};

/// Convert a triangle mesh to a narrow-band signed distance field.
/// @param points_m           vertex positions, metres, sim frame
/// @param triangles          vertex indices
/// @param voxel_size_m       voxel size, metres
/// @param half_width_voxels  narrow band half-width, in voxel units
/// @param sheet_half_thickness_m  half the thickness given to open sheets, metres
/// @throw std::invalid_argument for an empty mesh or out-of-range indices
ScanConversion scan_convert(const std::vector<openvdb::Vec3d>& points_m,
                            const std::vector<openvdb::Vec3I>& triangles,
                            double voxel_size_m, int half_width_voxels,
                            double sheet_half_thickness_m);

} // namespace snowpipe
