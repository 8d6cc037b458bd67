#include "detail/winding_number.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace snowpipe::detail {

namespace {
constexpr double kInvFourPi = 0.25 / M_PI;
constexpr uint32_t kLeafSize = 8;

// Signed solid angle of triangle (a, b, c) seen from the origin (van Oosterom & Strackee 1983).
double solid_angle(const openvdb::Vec3d& a, const openvdb::Vec3d& b, const openvdb::Vec3d& c)
{
    const double la = a.length(), lb = b.length(), lc = c.length();
    const double numerator = a.dot(b.cross(c));
    const double denominator = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
    return 2.0 * std::atan2(numerator, denominator);
}
} // namespace

WindingNumber::WindingNumber(const std::vector<openvdb::Vec3d>& points,
                             const std::vector<openvdb::Vec3I>& triangles,
                             const std::vector<uint32_t>& subset, bool flip)
{
    const size_t n = subset.size();
    m_a.resize(n); m_b.resize(n); m_c.resize(n);
    for (size_t i = 0; i < n; ++i) {
        const openvdb::Vec3I& t = triangles[subset[i]];
        m_a[i] = points[t[0]];
        m_b[i] = flip ? points[t[2]] : points[t[1]];
        m_c[i] = flip ? points[t[1]] : points[t[2]];
    }
    m_triangles.resize(n);
    std::iota(m_triangles.begin(), m_triangles.end(), 0u);
    m_nodes.reserve(2 * n / kLeafSize + 2);
    if (n > 0) build(0, static_cast<uint32_t>(n));
    // Store the corners in tree order so a leaf's triangles sit side by side in memory; the
    // sums run over the same triangles in the same order, so the values do not change.
    std::vector<openvdb::Vec3d> a(n), b(n), c(n);
    for (size_t i = 0; i < n; ++i) {
        a[i] = m_a[m_triangles[i]];
        b[i] = m_b[m_triangles[i]];
        c[i] = m_c[m_triangles[i]];
    }
    m_a.swap(a); m_b.swap(b); m_c.swap(c);
}

int32_t WindingNumber::build(uint32_t first, uint32_t count)
{
    const int32_t index = static_cast<int32_t>(m_nodes.size());
    m_nodes.emplace_back();
    Node node;
    node.first = first;
    node.count = count;
    double area_total = 0.0;
    openvdb::Vec3d lo(std::numeric_limits<double>::max()), hi(-std::numeric_limits<double>::max());
    openvdb::Vec3d centroid_sum(0.0);
    for (uint32_t i = first; i < first + count; ++i) {
        const uint32_t t = m_triangles[i];
        const openvdb::Vec3d area_normal = 0.5 * (m_b[t] - m_a[t]).cross(m_c[t] - m_a[t]);
        const double area = area_normal.length();
        node.normal_sum += area_normal;
        centroid_sum += area * (m_a[t] + m_b[t] + m_c[t]) / 3.0;
        area_total += area;
        for (const auto* p : {&m_a[t], &m_b[t], &m_c[t]}) {
            lo = openvdb::math::minComponent(lo, *p);
            hi = openvdb::math::maxComponent(hi, *p);
        }
    }
    node.centroid = area_total > 0.0 ? centroid_sum / area_total : 0.5 * (lo + hi);
    for (uint32_t i = first; i < first + count; ++i) {
        const uint32_t t = m_triangles[i];
        for (const auto* p : {&m_a[t], &m_b[t], &m_c[t]})
            node.radius = std::max(node.radius, (*p - node.centroid).length());
    }
    if (count > kLeafSize) {
        const openvdb::Vec3d extent = hi - lo;
        const int axis = extent[0] > extent[1] ? (extent[0] > extent[2] ? 0 : 2)
                                               : (extent[1] > extent[2] ? 1 : 2);
        const uint32_t half = count / 2;
        auto centre = [&](uint32_t t) { return m_a[t][axis] + m_b[t][axis] + m_c[t][axis]; };
        std::nth_element(m_triangles.begin() + first, m_triangles.begin() + first + half,
                         m_triangles.begin() + first + count,
                         [&](uint32_t x, uint32_t y) { return centre(x) < centre(y); });
        node.left = build(first, half);
        node.right = build(first + half, count - half);
    }
    m_nodes[index] = node;
    return index;
}

double WindingNumber::exact(const openvdb::Vec3d& q, uint32_t first, uint32_t count) const
{
    double omega = 0.0;
    for (uint32_t i = first; i < first + count; ++i) omega += solid_angle(m_a[i] - q, m_b[i] - q, m_c[i] - q);
    return omega;
}

double WindingNumber::operator()(const openvdb::Vec3d& q, double beta) const
{
    if (m_nodes.empty()) return 0.0;
    double omega = 0.0;
    int32_t stack[128];
    int top = 0;
    stack[top++] = 0;
    while (top > 0) {
        const Node& node = m_nodes[stack[--top]];
        const openvdb::Vec3d d = node.centroid - q;
        const double dist = d.length();
        if (dist > beta * node.radius) {
            omega += node.normal_sum.dot(d) / (dist * dist * dist);
        } else if (node.left < 0 || top > 120) {
            omega += exact(q, node.first, node.count);
        } else {
            stack[top++] = node.left;
            stack[top++] = node.right;
        }
    }
    return omega * kInvFourPi;
}

} // namespace snowpipe::detail
