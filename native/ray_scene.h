/// @file ray_scene.h
/// @brief Ray queries against the scene's triangles on Embree 3 (Debian's libembree3): one
/// static scene per shot, built once from the ingest triangles.
///
/// Sim frame throughout: metres, Z up. Queries are const and safe from many threads at once;
/// each answer depends only on the ray, never on the thread count or the BVH's layout.
#pragma once

#include <openvdb/openvdb.h>

#include <limits>
#include <memory>
#include <vector>

namespace snowpipe {

class RayScene {
public:
    /// @param points_m   vertex positions, metres, sim frame
    /// @param triangles  vertex indices into @a points_m
    /// @throw std::invalid_argument for an empty mesh or an index out of range,
    ///        std::runtime_error when Embree cannot build the scene (the message is Embree's)
    RayScene(const std::vector<openvdb::Vec3d>& points_m, const std::vector<openvdb::Vec3I>& triangles);
    ~RayScene();
    RayScene(const RayScene&) = delete;
    RayScene& operator=(const RayScene&) = delete;

    /// Whether origin + t * direction meets a triangle for some t in (0, @a t_max] (metres);
    /// @a direction is a unit vector.
    bool occluded(const openvdb::Vec3d& origin, const openvdb::Vec3d& direction,
                  double t_max = std::numeric_limits<double>::infinity()) const;

    /// The distance t (metres) to the first triangle along the ray within (0, @a t_max], or a
    /// negative value where the ray meets none; @a direction is a unit vector.
    double first_hit(const openvdb::Vec3d& origin, const openvdb::Vec3d& direction,
                     double t_max = std::numeric_limits<double>::infinity()) const;

    size_t triangle_count() const { return m_triangles; }

private:
    struct Impl;
    std::unique_ptr<Impl> m_impl;
    size_t m_triangles = 0;
};

} // namespace snowpipe
