/// @file detail/fluid_impl.h
/// @brief The state and the member functions of FluidSolver::Impl, shared by the translation units
/// that define them: native/fluid.cpp (classification, projection, driver) and
/// native/fluid_advection.cpp (ghost layer, advection, viscosity, vorticity confinement).
///
/// Internal: only native/fluid*.cpp include it.
#pragma once

#include "detail/fluid_grid.h"
#include "fluid.h"
#include "fluid_pressure.h"

#include <algorithm>
#include <array>
#include <cstdint>
#include <functional>
#include <vector>

namespace snowpipe {

/// @cond SNOWPIPE_INTERNAL
struct FluidSolver::Impl {
    using Vec3d = openvdb::Vec3d;
    using FaceField = detail::FaceField;
    using PressureSystem = detail::PressureSystem;

    std::array<int, 3> n{1, 1, 1};
    Vec3d origin{0.0};
    double h = 1.0;
    FluidSettings set;
    FluidStats stats;
    std::array<BoundaryCondition, 6> bc;
    std::vector<uint8_t> solid;
    std::array<FaceField, 3> vel, adv, scratch, lo, hi;
    /// per face: 0 free, 1 fixed 0 (a wall's normal component), 2 fixed to the boundary value,
    /// 3 inside a solid (both cells solid): the mean of its free neighbours (extrapolate_into_solids)
    std::array<std::vector<uint8_t>, 3> fixed;
    /// confine_vorticity's per-cell fields (centred velocity, vorticity, its magnitude, force),
    /// kept so that a step does not allocate them anew.
    std::vector<Vec3d> vort_uc, vort_w, vort_f;
    std::vector<double> vort_wm;
    PressureSystem ps;
    bool dirty = true;
    double max_speed = 0.0;
    std::function<bool()> interrupter;

    size_t cell(int i, int j, int k) const
    {
        return (size_t(i) * size_t(n[1]) + size_t(j)) * size_t(n[2]) + size_t(k);
    }
    size_t cell_count() const { return size_t(n[0]) * size_t(n[1]) * size_t(n[2]); }
    int grain() const { return set.grain_size; }

    void init();

    // ---- classification -------------------------------------------------------------------

    void rebuild();

    void ensure_built()
    {
        if (dirty) rebuild();
    }

    // ---- boundary handling ----------------------------------------------------------------

    double fixed_value(int c, const int ijk[3], uint8_t flag) const;

    void enforce_fixed(std::array<FaceField, 3>& F) const;

    /// Give every face inside a solid next to the fluid the mean of its free neighbours: the
    /// tangential velocity a free-slip wall carries, so that sampling and the semi-Lagrangian
    /// back-traces near a wall no longer blend in the solid's zeros, which acted as a no-slip
    /// wall and slowed the first cell along every wall (the wind beside fig12_drift's cube was
    /// 0.4x the far field's, not faster; test_fluid test07b).
    void extrapolate_into_solids(std::array<FaceField, 3>& F) const;

    /// Fill the ghost layer of component @a c (x, then y, then z, so edges and corners are set).
    void fill_ghosts(FaceField& f, int c) const;

    void fill_all_ghosts(std::array<FaceField, 3>& F) const;

    // ---- sampling ---------------------------------------------------------------------------

    /// Velocity (m/s) at @a x given in cell units from the origin, from field F (ghosts filled).
    Vec3d sample_velocity(const std::array<FaceField, 3>& F, const Vec3d& x) const
    {
        Vec3d u;
        for (int c = 0; c < 3; ++c) {
            const Vec3d q(x[0] - detail::comp_offset(c, 0), x[1] - detail::comp_offset(c, 1),
                          x[2] - detail::comp_offset(c, 2));
            u[c] = detail::sample_field(F[c], q);
        }
        return u;
    }

    Vec3d clamp_to_domain(const Vec3d& x) const
    {
        return Vec3d(std::min(std::max(x[0], 0.0), double(n[0])),
                     std::min(std::max(x[1], 0.0), double(n[1])),
                     std::min(std::max(x[2], 0.0), double(n[2])));
    }

    /// vel at face id of component c (equal to sample_velocity there, without the trilinear cost):
    /// its own sample, and the mean of the four nearest samples of each other component.
    Vec3d face_velocity(int c, const Vec3d& x) const;

    /// RK2 trace from face x (cell units) of component c over dt_cells through the old field.
    Vec3d trace_face(int c, const Vec3d& x, double dt_cells) const;

    /// Re-fill vel's ghost layer (velocity() reads it) and the max-speed bound after a change.
    void refresh();

    void update_max_speed();

    // ---- one step ---------------------------------------------------------------------------

    /// Calls f(id, ijk) for every free (not fixed) face of component c; every face field of
    /// component c (vel, adv, a projection's target) shares vel[c]'s layout, so id indexes any.
    template <class F>
    void for_free_face_indices(int c, const F& f) const
    {
        const FaceField& g = vel[c];
        const std::vector<uint8_t>& fx = fixed[c];
        detail::parallel_range(g.m[0], grain(), [&](int i0, int i1) {
            for (int i = i0; i < i1; ++i)
                for (int j = 0; j < g.m[1]; ++j)
                    for (int k = 0; k < g.m[2]; ++k) {
                        const size_t id = g.idx(i, j, k);
                        if (fx[id]) continue;
                        int ijk[3] = {i, j, k};
                        f(id, ijk);
                    }
        });
    }

    /// Calls f(id, x) for every free face of component c, x its position in cell units.
    template <class F>
    void for_free_faces(int c, const F& f) const
    {
        for_free_face_indices(c, [&](size_t id, const int* ijk) {
            f(id, Vec3d(ijk[0] + detail::comp_offset(c, 0), ijk[1] + detail::comp_offset(c, 1),
                        ijk[2] + detail::comp_offset(c, 2)));
        });
    }

    static Vec3d to_comp(int c, const Vec3d& x)
    {
        return Vec3d(x[0] - detail::comp_offset(c, 0), x[1] - detail::comp_offset(c, 1),
                     x[2] - detail::comp_offset(c, 2));
    }

    /// adv = A(vel): semi-Lagrangian (RK2 back-trace, trilinear), optionally corrected by
    /// MacCormack or BFECC; both fall back to the semi-Lagrangian value where the corrected one
    /// leaves the range of the eight samples the back-trace landed among (Selle et al. 2008).
    void advect(double dt);

    void diffuse(double dt);

    /// Fedkiw-Stam-Jensen vorticity confinement f = eps h (N x omega), from the advected field.
    void confine_vorticity(double dt);

    // ---- projection -------------------------------------------------------------------------

    double dot(const std::vector<double>& a, const std::vector<double>& b) const;

    /// Divergence-free projection of F (in place).
    void project_field(std::array<FaceField, 3>& F);

    /// PCG on A phi = rhs, warm-started from the last phi.
    void solve_pressure();

    // ---- driver -----------------------------------------------------------------------------

    double stable_dt() const;

    double step(double dt);

    /// |u(n+1) - u(n)|_2 / |u(n+1)|_2 over free faces (after step(): vel = new, adv = old).
    double relative_change() const;

    bool solve_steady(double tolerance, uint64_t max_steps);

    uint64_t average(uint64_t steps);

    size_t set_mask(const std::vector<uint8_t>& mask);
};
/// @endcond

} // namespace snowpipe
