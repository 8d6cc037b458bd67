/// @file repose.h
/// @brief The angle of repose as a limit on the snow that has landed (paper 4.1): no part of the
/// snow's top surface may be steeper than theta_AOR allows.
///
/// Each deposit keeps its own flank stable (deposit.h), but deposits side by side add up, and at
/// an edge the snow on top keeps rising while the bare side beneath it does not: the snow would
/// grow into a cliff. Once per frame the snow's top surface is lowered to the highest surface
/// under it whose slope nowhere exceeds tan(90 deg - theta_AOR) and that never cuts into the
/// solid (the largest stable pile under the snow, an eikonal envelope over the columns), and what
/// lay above it moves on as slide packages.
///
/// Sim frame: metres, Z up. Columns are the level set's voxel columns along Z.
#pragma once

#include <openvdb/openvdb.h>

#include <vector>

namespace snowpipe {

/// Snow taken off by limit_to_angle_of_repose, column by column in a fixed order.
struct SlidSnow {
    /// Where each column's snow comes to rest, metres: down the stable surface, steepest descent
    /// from column to column, to the first column where it levels off (the foot of the slope, a
    /// drip line beside a wall or a body). A point off the scene's columns means it fell off.
    std::vector<openvdb::Vec3d> destinations;
    std::vector<uint8_t> fell_off;       ///< the slope ran off the edge of every surface below
    std::vector<double> volumes_m3;      ///< the snow each of those columns lost
    double total_m3 = 0.0;
};

/// Lower the top surface of the snow in @a phi_dynamic wherever it is steeper than
/// theta_AOR = @a angle_of_repose_deg allows, never below @a phi_static's top. Columns whose top
/// drops by less than @a tolerance_m are left alone. Voxels that change are added to @a changed
/// (renormalize them afterwards). The volume taken off is counted by inside_fraction, the deposits'
/// own estimator, so that the caller can book it exactly.
SlidSnow limit_to_angle_of_repose(openvdb::FloatGrid& phi_dynamic, const openvdb::FloatGrid& phi_static,
                                  double angle_of_repose_deg, double tolerance_m, openvdb::MaskGrid& changed);

} // namespace snowpipe
