#include "ray_scene.h"

#include <embree3/rtcore.h>

#include <cmath>
#include <stdexcept>
#include <string>

namespace snowpipe {

namespace {
void record_error(void* user, RTCError code, const char* text)
{
    if (code == RTC_ERROR_NONE) return;
    auto* message = static_cast<std::string*>(user);
    if (message->empty()) *message = text ? text : "unknown Embree error";
}

RTCRay make_ray(const openvdb::Vec3d& o, const openvdb::Vec3d& d, double t_max)
{
    RTCRay ray;
    ray.org_x = float(o[0]);
    ray.org_y = float(o[1]);
    ray.org_z = float(o[2]);
    ray.dir_x = float(d[0]);
    ray.dir_y = float(d[1]);
    ray.dir_z = float(d[2]);
    ray.tnear = 0.0f;
    ray.tfar = std::isfinite(t_max) ? float(t_max) : std::numeric_limits<float>::infinity();
    ray.time = 0.0f;
    ray.mask = 0xFFFFFFFFu;
    ray.id = 0;
    ray.flags = 0;
    return ray;
}
} // namespace

struct RayScene::Impl {
    std::string error;
    RTCDevice device = nullptr;
    RTCScene scene = nullptr;

    ~Impl()
    {
        if (scene) rtcReleaseScene(scene);
        if (device) rtcReleaseDevice(device);
    }
    void check(const char* what)
    {
        if (!error.empty()) throw std::runtime_error(std::string("Embree: ") + what + ": " + error);
    }
};

RayScene::RayScene(const std::vector<openvdb::Vec3d>& points_m, const std::vector<openvdb::Vec3I>& triangles)
    : m_impl(std::make_unique<Impl>()), m_triangles(triangles.size())
{
    if (triangles.empty()) throw std::invalid_argument("ray scene: the mesh has no triangles");
    for (const auto& t : triangles)
        for (int k = 0; k < 3; ++k)
            if (t[k] >= points_m.size()) throw std::invalid_argument("ray scene: triangle index out of range");
    Impl& s = *m_impl;
    // Embree's default verbosity is silent; its tasks run on TBB, so the process's TBB cap
    // (--threads) bounds the BVH build too.
    s.device = rtcNewDevice("verbose=0");
    if (!s.device) throw std::runtime_error("Embree: cannot create a device (rtcNewDevice failed)");
    rtcSetDeviceErrorFunction(s.device, record_error, &s.error);
    s.scene = rtcNewScene(s.device);
    // Robust traversal: a ray along a shared edge must not slip between its two triangles.
    rtcSetSceneFlags(s.scene, RTC_SCENE_FLAG_ROBUST);
    RTCGeometry geometry = rtcNewGeometry(s.device, RTC_GEOMETRY_TYPE_TRIANGLE);
    auto* vertices = static_cast<float*>(rtcSetNewGeometryBuffer(
        geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), points_m.size()));
    auto* indices = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
        geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), triangles.size()));
    s.check("allocating the scene's buffers");
    for (size_t i = 0; i < points_m.size(); ++i)
        for (int k = 0; k < 3; ++k) vertices[3 * i + k] = float(points_m[i][k]);
    for (size_t i = 0; i < triangles.size(); ++i)
        for (int k = 0; k < 3; ++k) indices[3 * i + k] = triangles[i][k];
    rtcCommitGeometry(geometry);
    rtcAttachGeometry(s.scene, geometry);
    rtcReleaseGeometry(geometry);
    rtcCommitScene(s.scene);
    s.check("building the scene");
}

RayScene::~RayScene() = default;

bool RayScene::occluded(const openvdb::Vec3d& origin, const openvdb::Vec3d& direction, double t_max) const
{
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    RTCRay ray = make_ray(origin, direction, t_max);
    rtcOccluded1(m_impl->scene, &context, &ray);
    return ray.tfar < 0.0f;  // Embree marks an occluded ray with tfar = -inf
}

double RayScene::first_hit(const openvdb::Vec3d& origin, const openvdb::Vec3d& direction, double t_max) const
{
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    RTCRayHit hit;
    hit.ray = make_ray(origin, direction, t_max);
    hit.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    hit.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    rtcIntersect1(m_impl->scene, &context, &hit);
    return hit.hit.geomID == RTC_INVALID_GEOMETRY_ID ? -1.0 : double(hit.ray.tfar);
}

} // namespace snowpipe
