/// @file detail/winding_number.h
/// @brief Fast generalized winding numbers (Jacobson et al. 2013, Barill et al. 2018): the
/// inside/outside test that survives holes, cracks and unwelded seams in scanned meshes.
///
/// A bounding volume hierarchy stores per node the area-weighted normal sum and centroid; far
/// nodes contribute their dipole term, near leaves the exact solid angles. Points in metres.
#pragma once

#include <openvdb/openvdb.h>

#include <cstdint>
#include <vector>

namespace snowpipe::detail {

class WindingNumber {
public:
    /// Index @a triangles (a subset of a mesh over @a points); @a flip reverses orientation.
    WindingNumber(const std::vector<openvdb::Vec3d>& points,
                  const std::vector<openvdb::Vec3I>& triangles,
                  const std::vector<uint32_t>& subset, bool flip = false);

    /// Winding number at @a q: ~1 inside a closed outward-wound surface, ~0 outside, 1/2 on it.
    /// @a beta is the far-field acceptance ratio (distance / node radius).
    double operator()(const openvdb::Vec3d& q, double beta = 2.0) const;

    size_t size() const { return m_triangles.size(); }

private:
    struct Node {
        openvdb::Vec3d centroid{0.0};   // area-weighted (Vec3 does not zero itself)
        openvdb::Vec3d normal_sum{0.0}; // sum of area * unit normal
        double radius = 0.0;          // bounds every triangle vertex around centroid
        uint32_t first = 0, count = 0;// triangle range for leaves
        int32_t left = -1, right = -1;
    };
    int32_t build(uint32_t first, uint32_t count);
    double exact(const openvdb::Vec3d& q, uint32_t first, uint32_t count) const;

    std::vector<openvdb::Vec3d> m_a, m_b, m_c; // triangle corners, reordered by the tree
    std::vector<uint32_t> m_triangles;
    std::vector<Node> m_nodes;
};

} // namespace snowpipe::detail
