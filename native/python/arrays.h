/// @file python/arrays.h
/// @brief numpy <-> std::vector conversions shared by the binding files.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <openvdb/openvdb.h>

#include <cstring>
#include <vector>

namespace snowpipe::py {

namespace nb = nanobind;

template <typename T>
using Rows3 = nb::ndarray<const T, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;
template <typename T>
using Column = nb::ndarray<const T, nb::shape<-1>, nb::c_contig, nb::device::cpu>;

inline std::vector<openvdb::Vec3d> to_points(const Rows3<double>& a)
{
    std::vector<openvdb::Vec3d> out(a.shape(0));
    for (size_t i = 0; i < out.size(); ++i) out[i] = openvdb::Vec3d(a(i, 0), a(i, 1), a(i, 2));
    return out;
}

inline std::vector<openvdb::Vec3I> to_triangles(const Rows3<int32_t>& a)
{
    std::vector<openvdb::Vec3I> out(a.shape(0));
    for (size_t i = 0; i < out.size(); ++i) {
        for (int k = 0; k < 3; ++k) {
            if (a(i, k) < 0) throw nb::value_error("triangle indices must be >= 0");
            out[i][k] = static_cast<openvdb::Index32>(a(i, k));
        }
    }
    return out;
}

/// A numpy array that owns a copy of @a data, shaped (n, cols) or (n,) when cols == 0.
template <typename T>
nb::ndarray<nb::numpy, T> to_numpy(const T* data, size_t n, size_t cols)
{
    const size_t count = n * (cols ? cols : 1);
    T* buffer = new T[count ? count : 1];
    if (count) std::memcpy(buffer, data, count * sizeof(T));
    nb::capsule owner(buffer, [](void* p) noexcept { delete[] static_cast<T*>(p); });
    if (cols == 0) return nb::ndarray<nb::numpy, T>(buffer, {n}, owner);
    return nb::ndarray<nb::numpy, T>(buffer, {n, cols}, owner);
}

} // namespace snowpipe::py
