/// @file detail/columns.h
/// @brief The top-view column walk shared by the angle-of-repose limit (repose.cpp) and drifting
/// snow (drift.cpp): where a voxel column along Z first enters a level set, seen from above.
#pragma once

#include "../levelset.h"

#include <openvdb/openvdb.h>

#include <algorithm>
#include <cmath>

#include <limits>

namespace snowpipe::detail {

constexpr float kNoTop = std::numeric_limits<float>::quiet_NaN();

/// Highest z (metres) below which the column (i, j) enters the level set, marching down from k_hi
/// to k_lo and interpolating between voxel centres; NaN if it never does.
inline float column_top(const openvdb::FloatGrid::ConstAccessor& acc, int i, int j, int k_lo, int k_hi, double dx)
{
    float above = acc.getValue(openvdb::Coord(i, j, k_hi));
    for (int k = k_hi - 1; k >= k_lo; --k) {
        const float value = acc.getValue(openvdb::Coord(i, j, k));
        if (above > 0.0f && value <= 0.0f) {
            const double t = above / double(above - value);  // from voxel k + 1 down towards k
            return static_cast<float>((k + 1 - t) * dx);
        }
        above = value;
    }
    return kNoTop;
}

/// Move the top of column (i, j) of @a phi_dynamic from @a old_top to @a new_top (metres): every
/// band voxel within @a band of either measures its vertical distance to the new top (an upper
/// bound; renormalization makes it exact), never outside @a solid's own surface (phi_D <= phi_S).
/// Lowering only raises phi, raising only lowers it, and only from half a voxel below @a base (the
/// solid's top) up: below it lies the solid, or air under a sheet that must stay air. Changed
/// voxels go into @a changed. Returns the change of the column's inside_fraction sum, in voxels
/// (positive: the column gained).
inline double move_column_top(openvdb::FloatGrid::Accessor& acc, const openvdb::FloatGrid::ConstAccessor& solid,
                              openvdb::MaskGrid::Accessor& changed, int i, int j, float old_top, float new_top,
                              float base, float band, double dx)
{
    const bool lower = new_top < old_top;
    const int k0 = static_cast<int>(std::floor((std::min(old_top, new_top) - band) / dx));
    const int k1 = static_cast<int>(std::ceil((std::max(old_top, new_top) + band) / dx));
    double gained = 0.0;
    for (int k = k0; k <= k1; ++k) {
        if (!lower && k * dx < base - 0.5 * dx) continue;
        const openvdb::Coord ijk(i, j, k);
        const float old_value = acc.getValue(ijk);
        const float moved = static_cast<float>(k * dx - new_top);
        const float value = openvdb::math::Clamp(
            lower ? std::min(std::max(old_value, moved), solid.getValue(ijk)) : std::min(old_value, moved), -band, band);
        if (lower ? !(value > old_value) : !(value < old_value)) continue;
        gained += inside_fraction(value, dx) - inside_fraction(old_value, dx);
        acc.setValue(ijk, value);
        changed.setValueOn(ijk);
    }
    return gained;
}

} // namespace snowpipe::detail
