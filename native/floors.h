/// @file floors.h
/// @brief Floors: the places on phi_static where snow can lie, one per upward crossing of the
/// zero level set along each vertical voxel column, several to a column under overhangs (a board
/// over the ground, a bunny's back over the ground beneath its belly). The exposure method keeps
/// its snow on them as a vertical depth and builds phi_dynamic from that depth.
///
/// Sim frame: metres, Z up. Column (i, j) is the vertical line through the voxel centres
/// x = i dx, y = j dx of phi_static's transform (voxel centres sit at integer index coordinates).
#pragma once

#include "deposit.h"
#include "levelset.h"

#include <array>
#include <cstdint>
#include <functional>
#include <utility>
#include <vector>

namespace snowpipe {

struct Floor {
    int32_t i = 0, j = 0;       ///< the column
    double z = 0.0;             ///< height of the bare surface, metres
    /// Height of the next solid above in the column (the underside of an overhang), metres;
    /// infinity under open sky.
    double ceiling = 0.0;
    openvdb::Vec3d normal{0.0}; ///< unit, phi_static's gradient at the floor point
    bool stable = false;        ///< theta >= theta_AOR (paper 4.1), and not a wall (n_z >= kMinFloorNz)
    bool receives = false;      ///< snowpipe:receive: snow may lie here (at all)
    /// Snow that falls here stays: stable and receiving. Snow on a receiving floor that is not
    /// stable is only ever fill, propped up by the snow around it.
    bool holding() const { return stable && receives; }
};

/// How a floor meets the column beside it.
enum class FloorLink : uint8_t {
    none,       ///< the neighbouring column has no floor at all: past the scene's edge
    connected,  ///< the same surface goes on there (a floor within kConnectSlope of this one)
    drop,       ///< its nearest floor lies far below in open air: a roof's or a board's edge, a cliff
    step_up,    ///< a solid goes on beside this floor: the foot of a wall, or the underside of an overhang
};

/// Whether snow may lie on the surface at @a point (snowpipe:receive).
using ReceiveTest = std::function<bool(const openvdb::Vec3d& point)>;

class FloorSet {
public:
    static constexpr int kNeighbours = 8;
    /// Neighbour n's column offset (di, dj): the four faces first, then the diagonals.
    static const std::array<std::array<int, 2>, kNeighbours> kOffsets;
    /// Two floors of neighbouring columns lie on one surface when their heights differ by at most
    /// this many times the columns' distance (a 76 degree slope), plus half a voxel.
    static constexpr double kConnectSlope = 4.0;
    /// A floor whose normal has a smaller z is a wall: a column meets it too rarely to sample it.
    static constexpr double kMinFloorNz = 0.1;

    /// Every upward crossing of @a phi_static's zero level set (phi <= 0 below, > 0 above) along
    /// the voxel columns, sorted by column and height. @a angle_of_repose_deg sets the floors'
    /// stability, @a receives their snowpipe:receive flag.
    FloorSet(const openvdb::FloatGrid& phi_static, double angle_of_repose_deg, const ReceiveTest& receives);

    size_t size() const { return m_floors.size(); }
    const Floor& operator[](size_t f) const { return m_floors[f]; }
    double voxel_size() const { return m_dx; }
    /// The floor point (i dx, j dx, z), metres.
    openvdb::Vec3d point(size_t f) const;
    /// Floors of column (i, j) as the index range [first, second), lowest first; empty outside.
    std::pair<size_t, size_t> column(int i, int j) const;
    /// Where something falling down column (i, j) from height @a z lands: the highest floor at
    /// most half a voxel above @a z, or -1 when the column has none (it falls off the scene).
    int64_t below(int i, int j, double z) const;
    /// The floor of neighbour @a n (kOffsets) of floor @a f, -1 unless the link is connected.
    int64_t neighbour(size_t f, int n) const { return m_neighbour[f * kNeighbours + n]; }
    FloorLink link(size_t f, int n) const { return m_link[f * kNeighbours + n]; }
    /// Horizontal distance (metres) to neighbour @a n's column.
    double distance(int n) const { return n < 4 ? m_dx : m_dx * M_SQRT2; }

private:
    void link_neighbours();

    double m_dx = 0.0;
    std::vector<Floor> m_floors;
    openvdb::Coord::ValueType m_i0 = 0, m_j0 = 0;
    int m_ni = 0, m_nj = 0;
    std::vector<uint32_t> m_column_start;  ///< m_ni * m_nj + 1 offsets into m_floors
    std::vector<int64_t> m_neighbour;
    std::vector<FloorLink> m_link;
};

/// phi_dynamic for snow lying on @a floors with vertical depth @a depth_m[f] (metres): phi_static united with the snow, each floor's
/// snow a column from the floor to its top. Values are vertical distances scaled by the top's
/// slope, a first-order signed distance that renormalize_local() then corrects; every voxel
/// whose value differs from phi_static is set in @a changed. @a half_width_voxels: phi_static's
/// narrow band.
openvdb::FloatGrid::Ptr snow_covered_surface(const openvdb::FloatGrid& phi_static, const FloorSet& floors,
                                            const std::vector<double>& depth_m, int half_width_voxels,
                                            openvdb::MaskGrid& changed);

} // namespace snowpipe
