/// @file fluid_pressure.h
/// @brief The pressure system of the fluid solver and its preconditioners: a multigrid V-cycle
/// (red-black Gauss-Seidel smoothing, a dense Cholesky solve on the coarsest level), MIC(0) and
/// Jacobi.
///
/// Internal to native/fluid*.cpp: FluidSolver::Impl builds a PressureSystem from its fluid cells
/// and runs the PCG; this file supplies A x and the preconditioner z ~ A^-1 r.
#pragma once

#include "fluid.h"

#include <array>
#include <cstddef>
#include <cstdint>
#include <vector>

/// @cond SNOWPIPE_INTERNAL
namespace snowpipe::detail {

// ------------------------------------------------------------------------------------------
// Pressure system: A phi = b with A = (number of open faces) - (open neighbours), i.e. -h^2 Lap

enum NeighbourBit : uint8_t { kXm = 1, kXp = 2, kYm = 4, kYp = 8, kZm = 16, kZp = 32 };

struct PLevel {
    std::array<int, 3> n{0, 0, 0};
    size_t count = 0;
    size_t s0 = 0, s1 = 0;
    std::vector<uint8_t> fluid;
    std::vector<uint8_t> nb;  ///< NeighbourBit set: connected to that neighbour
    std::vector<double> diag;
    std::vector<double> x, b, r;
    // coarsest level: dense Cholesky over its fluid cells
    bool dense = false;
    std::vector<int> dense_of;
    std::vector<size_t> dense_cells;
    std::vector<double> chol;

    size_t idx(int i, int j, int k) const { return size_t(i) * s0 + size_t(j) * s1 + size_t(k); }
};

struct PressureSystem {
    std::vector<PLevel> levels;
    std::vector<int> comp;                  ///< component id per fluid cell, -1 elsewhere
    std::vector<uint8_t> comp_singular;     ///< per component: no outflow face (pinned)
    bool any_singular = false;
    std::vector<double> mic;                ///< MIC(0) factor on level 0
    std::vector<double> phi, rhs, r, z, p, q;
    std::vector<double> comp_sum, comp_count;
};

/// Rebuild @a ps for the domain of @a n cells whose fluid cells are flagged in @a fluid (C order):
/// connected components (a component with no outflow face is singular and gets pinned), the
/// multigrid levels, the MIC(0) factor for Preconditioner::mic0, and zeroed PCG vectors (phi
/// keeps its values in fluid cells as a warm start). @a outflow flags the domain faces in Face order.
void build_pressure_system(PressureSystem& ps, const std::array<int, 3>& n, const std::vector<uint8_t>& fluid,
                           const std::array<bool, 6>& outflow, Preconditioner preconditioner);

/// y = A x on a level.
void level_apply(const PLevel& L, const std::vector<double>& x, std::vector<double>& y, int grain);

/// z = M^-1 r on level 0 for @a preconditioner (ps.q is scratch for MIC(0)).
void precondition(PressureSystem& ps, Preconditioner preconditioner, const std::vector<double>& r,
                  std::vector<double>& z, int grain);

} // namespace snowpipe::detail
/// @endcond
