/// @file fluid.h
/// @brief Stam stable-fluids wind solver on a regular MAC grid (paper 4, [Sta99]).
///
/// The fluid domain is a box of cubic cells covering the scene. Velocities live on cell faces
/// (MAC staggering); pressure lives at cell centres. One step is: semi-Lagrangian advection
/// (RK2 back-trace, trilinear; optionally MacCormack or BFECC with min/max clamping), an explicit
/// viscosity term, optional vorticity confinement, and a pressure projection solved with
/// preconditioned conjugate gradients (multigrid V-cycle, MIC(0) or Jacobi preconditioner) to
/// a relative residual. Cells whose centre lies inside phi_dynamic (phi < 0) are solid. A face
/// between a solid and a fluid cell is a wall (zero velocity through it); a face inside a solid
/// carries the mean of its fluid neighbours, so the walls are free-slip: at a few cells across a
/// body the grid cannot resolve a boundary layer, and blending in zeros there acted as a
/// numerical no-slip wall that slowed the whole first cell along it.
///
/// Frames and units: the simulation frame (metres, right-handed, Z up, gravity along -Z), m/s,
/// seconds. Cell (i, j, k) spans origin + h * [i, i+1] x [j, j+1] x [k, k+1]; flat cell arrays
/// are C-ordered (x slowest, z fastest), the same order as a numpy (nx, ny, nz) array.
///
/// Threading: every parallel loop writes disjoint data and every reduction sums fixed-size
/// chunks in a fixed order, so results do not depend on the number of threads or on
/// grain_size (0 runs serially).
#pragma once

#include "wind.h"

#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace snowpipe {

enum class AdvectionScheme { semi_lagrangian, maccormack, bfecc };
enum class Preconditioner { multigrid, mic0, jacobi };

/// What a domain face imposes.
enum class BoundaryKind {
    velocity, ///< Dirichlet velocity: 0 = no-slip wall, tangential = moving lid, normal = inflow
    slip,     ///< free-slip wall: zero normal velocity, zero tangential gradient
    outflow,  ///< open: pressure 0 outside, zero velocity gradient
};

/// Domain faces, in the order the solver stores them.
enum class Face { x_min = 0, x_max, y_min, y_max, z_min, z_max };

struct BoundaryCondition {
    BoundaryKind kind = BoundaryKind::velocity;
    openvdb::Vec3d velocity_mps{0.0}; ///< used by BoundaryKind::velocity, sim frame m/s
    /// > 0: velocity_mps is the wind at profile_reference_height_m above the domain's floor and
    /// varies with height z by the atmospheric boundary layer's log law, ln(z / z0) / ln(z_ref / z0)
    /// (zero below z0), with this roughness z0 in metres; 0: uniform.
    double profile_roughness_m = 0.0;
    double profile_reference_height_m = 10.0;
    /// The profile's factor at height @a z_m above the floor; exactly 1 for a uniform condition.
    double profile(double z_m) const
    {
        if (!(profile_roughness_m > 0.0)) return 1.0;
        if (!(z_m > profile_roughness_m)) return 0.0;
        return std::log(z_m / profile_roughness_m) / std::log(profile_reference_height_m / profile_roughness_m);
    }
};

/// Numerical settings of a FluidSolver.
struct FluidSettings {
    double viscosity_m2ps = 1.5e-5;       ///< kinematic viscosity (air: 1.5e-5 m^2/s); explicit
    AdvectionScheme advection = AdvectionScheme::semi_lagrangian;
    double vorticity_epsilon = 0.0;       ///< vorticity confinement strength (0 disables)
    double cfl = 1.0;                     ///< automatic dt = cfl * h / max speed (and the viscous limit)
    Preconditioner preconditioner = Preconditioner::multigrid;
    double pressure_tolerance = 1e-6;     ///< relative residual |b - Ap| / |b| of the pressure solve
    int pressure_max_iterations = 1000;
    int grain_size = 1;                   ///< rows per TBB task; 0 = serial
};

/// Running statistics of a solver (and of FluidWind re-solves).
struct FluidStats {
    uint64_t steps = 0;                    ///< time steps taken in total
    uint64_t steady_steps = 0;             ///< steps taken by the last solve_steady()
    uint64_t steady_solves = 0;            ///< solve_steady() calls
    bool steady_converged = false;         ///< whether the last solve_steady() met its tolerance
    double steady_change = 0.0;            ///< last relative change rate (see solve_steady)
    uint64_t resolves = 0;                 ///< re-solves after a classification change (FluidWind)
    uint64_t averaged_steps = 0;           ///< steps in the last average() (0: the last solve converged)
    int pressure_iterations = 0;           ///< CG iterations of the last pressure solve
    double pressure_residual = 0.0;        ///< relative residual of the last pressure solve
    bool pressure_converged = true;        ///< whether the last pressure solve met its tolerance
    uint64_t pressure_iterations_total = 0;
    double max_divergence = 0.0;           ///< max |div u| over fluid cells after the last projection, 1/s
    double last_dt = 0.0;                  ///< seconds
    uint64_t fluid_cells = 0;
    uint64_t solid_cells = 0;
    uint64_t reclassified_cells = 0;       ///< cells that changed class in update_solids, in total (FluidWind)
    uint64_t projections_only = 0;         ///< update_solids changes below the re-solve threshold (FluidWind)
};

/// What a checkpoint needs for a solver to go on exactly as it would have (FluidSolver::state).
struct FluidSolverState {
    std::vector<uint8_t> solid;      ///< per cell, C order
    std::vector<double> velocity;    ///< the three face fields one after another, ghost layers included
    std::vector<double> potential;   ///< the pressure solve's warm start, per cell
    FluidStats stats;
};

/// The velocity/pressure state and the stepping of one fluid domain.
class FluidSolver {
public:
    /// @param origin_m     minimum corner of the domain, metres (sim frame)
    /// @param cell_size_m  edge length h of the cubic cells, metres
    /// @param dims         cell counts (nx, ny, nz), each >= 1; nz = 1 with slip z faces is 2D
    /// @throw std::invalid_argument on a non-positive cell size or dimension
    FluidSolver(const openvdb::Vec3d& origin_m, double cell_size_m,
                const std::array<int, 3>& dims, const FluidSettings& settings = {});
    ~FluidSolver();
    FluidSolver(FluidSolver&&) noexcept;
    FluidSolver& operator=(FluidSolver&&) noexcept;

    const std::array<int, 3>& dims() const;
    const openvdb::Vec3d& origin() const;
    double cell_size() const;
    /// Maximum corner of the domain: origin + h * dims, metres.
    openvdb::Vec3d domain_max() const;
    const FluidSettings& settings() const;
    const FluidStats& stats() const;
    FluidStats& stats();

    /// Set the condition on one domain face (default: no-slip walls everywhere).
    void set_boundary(Face face, const BoundaryCondition& bc);
    const BoundaryCondition& boundary(Face face) const;

    /// Replace the solid cells; @a mask holds nx*ny*nz bytes (non-zero = solid), C order.
    /// Faces of solid cells become zero. @return the number of cells whose class changed.
    /// @throw std::invalid_argument on a size mismatch
    size_t set_solid_mask(const std::vector<uint8_t>& mask);
    /// Solid where the cell centre has phi < 0 (BoxSampler in world space, sim frame metres).
    /// With @a hysteresis_m > 0 (metres) a fluid cell turns solid only below -hysteresis_m and a
    /// solid cell turns fluid only above +hysteresis_m, so a surface that lies on a row of cell
    /// centres does not flicker with renormalization noise.
    /// With @a ground_continues the scene's ground goes on past it: where nine in ten columns on
    /// the rim of the box of columns holding a solid cell are solid from the floor up, every column
    /// outside that box is solid up to the median floor-connected run inside it (snow
    /// included), if that is at most a tenth of the box's width: a ground sheet or slab, not a
    /// lone block. The wind then meets no leading edge to climb.
    /// @return the number of cells whose class changed
    size_t classify_solids(const openvdb::FloatGrid& phi, double hysteresis_m = 0.0,
                           bool ground_continues = false);
    const std::vector<uint8_t>& solid_mask() const;

    /// Set every free face to @a velocity_mps (fixed faces keep their boundary/solid value).
    void fill_velocity(const openvdb::Vec3d& velocity_mps);

    /// The automatic step: min(cfl * h / max speed, 0.9 * h^2 / (2 D nu)), seconds.
    double max_stable_dt() const;
    /// Advance one step of @a dt seconds (dt <= 0: max_stable_dt()). @return the dt used.
    double step(double dt = 0.0);
    /// Step with the automatic dt until the relative change rate
    ///   |u(n+1) - u(n)|_2 / |u(n+1)|_2 * (L / U) / dt
    /// (change per flow-through time L / U, L the largest domain extent, U the largest boundary
    /// speed, or the current max speed when every boundary is at rest) stays below @a tolerance
    /// for 3 consecutive steps, or @a max_steps steps were taken, or the interrupter fired.
    /// @return whether it converged
    bool solve_steady(double tolerance, uint64_t max_steps);
    /// Step @a steps times with the automatic dt and replace the field by the time average of
    /// those steps (the mean flow of an unsteady wake; still divergence-free, as each step is).
    /// @return the number of steps averaged (fewer when the interrupter fired)
    uint64_t average(uint64_t steps);
    /// Project the current field onto divergence-free (one pressure solve, warm-started).
    void project();

    /// Optional cancellation check, polled once per step by solve_steady (true = stop).
    void set_interrupter(std::function<bool()> interrupter);

    /// Trilinear velocity at @a position_m (metres, sim frame), m/s; positions outside the
    /// domain are clamped to its boundary. Thread-safe (read-only).
    openvdb::Vec3d velocity(const openvdb::Vec3d& position_m) const;
    /// Upper bound of |velocity()| over the domain, m/s (updated after each step).
    double max_speed() const;
    /// Cell-centred velocity (average of the two faces per axis), m/s.
    openvdb::Vec3d cell_velocity(int i, int j, int k) const;
    /// Pressure-like potential phi (u -= grad phi) at cell (i, j, k), m^2/s.
    double potential(int i, int j, int k) const;

    /// Everything later steps depend on, for a checkpoint (scratch fields are rebuilt).
    FluidSolverState state() const;
    /// Put back a state() of a solver with the same dimensions, settings and boundaries.
    /// @throw std::invalid_argument when an array's size does not match this grid
    void set_state(const FluidSolverState& state);

private:
    struct Impl;
    std::unique_ptr<Impl> m_impl;
};

/// Construction parameters of FluidWind (paper 4: "a fluid domain ... fully contains the scene").
struct FluidWindParams {
    openvdb::Vec3d domain_min_m{0.0};   ///< metres, sim frame; its z is the ground (a no-slip wall)
    openvdb::Vec3d domain_max_m{1.0};   ///< metres; rounded up to whole cells
    int resolution = 64;                ///< cells over the largest horizontal extent; cells are cubic
    openvdb::Vec3d wind_mps{0.0};       ///< global wind, m/s, sim frame
    FluidSettings settings{};
    double steady_tolerance = 1e-3;     ///< solve_steady tolerance at construction and on re-solve
    uint64_t max_steady_steps = 1000;   ///< step cap of the initial steady solve
    uint64_t resolve_max_steps = 150;   ///< step cap of each re-solve after update_solids
    uint64_t average_steps = 200;       ///< initial solve not converged: steps of the mean flow
    uint64_t resolve_average_steps = 50;///< a re-solve not converged: steps of the mean flow
    bool ground_slip = false;           ///< ground (z_min) wall: false = no-slip, true = free-slip
    /// wind.profile = "log": wind_mps is the wind at profile_reference_height_m above the ground and
    /// the inflow, side and top faces carry a log-law profile of this roughness z0 (metres); 0 = uniform.
    double profile_roughness_m = 0.0;
    double profile_reference_height_m = 10.0;
    /// update_solids re-solves once this many cells changed class since the last solve; smaller
    /// changes only project the field (new solid faces are walls, still divergence-free). 1 =
    /// re-solve on any change. Snow grows a cell at a time, so a threshold saves most re-solves.
    uint64_t resolve_min_changed_cells = 1;
    /// update_solids classifies with a hysteresis of this many phi voxels (0 = plain phi < 0);
    /// see FluidSolver::classify_solids.
    double classify_hysteresis_voxels = 0.0;
};

/// The "fluid" wind mode: a FluidSolver with the global wind at its inflow and side faces, open
/// outflow faces (those the wind leaves through), a wall at the ground (domain_min.z), and the
/// global wind outside the domain. Solved to steady state at construction.
///
/// There is no turbulence model: at air viscosity the wake of a bluff body is long and unsteady,
/// so solve_steady stops at its step cap (stats().steady_converged is false) and the field
/// becomes the mean over average_steps further steps. A larger viscosity (an eddy viscosity,
/// e.g. 0.01-0.1 m^2/s for metre-sized obstacles) gives a steady wake.
class FluidWind final : public WindField {
public:
    /// @param phi_dynamic  optional solid level set (sim frame metres; phi < 0 inside). Without
    ///                     it the field starts as the (projected) global wind and the first
    ///                     update_solids() call classifies the scene and runs the initial steady
    ///                     solve (max_steady_steps); later calls re-solve (resolve_max_steps).
    /// @throw std::invalid_argument on an empty domain or a resolution below 2
    explicit FluidWind(const FluidWindParams& params,
                       const openvdb::FloatGrid* phi_dynamic = nullptr);

    openvdb::Vec3d velocity(const openvdb::Vec3d& position_m) const override;
    double max_speed() const override;
    double cell_size() const override;
    /// Re-classify cells against @a phi_dynamic; re-solve (warm-started, up to
    /// resolve_max_steps; counted in stats().resolves) once resolve_min_changed_cells cells have
    /// changed since the last solve, else only project (stats().projections_only). The first
    /// call after a construction without phi runs the initial steady solve instead.
    /// @return cells changed by this call
    size_t update_solids(const openvdb::FloatGrid& phi_dynamic) override;

    bool contains(const openvdb::Vec3d& position_m) const;

    /// The solver's state plus the re-solve bookkeeping, so that a resumed run re-solves when
    /// the uninterrupted one would have.
    struct State {
        FluidSolverState solver;
        uint64_t changed_since_solve = 0;
        bool initial_solve_pending = false;
    };
    State state() const { return {m_solver.state(), m_changed_since_solve, m_initial_solve_pending}; }
    void set_state(const State& state)
    {
        m_solver.set_state(state.solver);
        m_changed_since_solve = state.changed_since_solve;
        m_initial_solve_pending = state.initial_solve_pending;
    }

    /// Whether the initial steady solve still waits for the first update_solids().
    bool initial_solve_pending() const { return m_initial_solve_pending; }
    const FluidWindParams& params() const { return m_params; }
    const FluidStats& stats() const { return m_solver.stats(); }
    void set_interrupter(std::function<bool()> interrupter) override { m_solver.set_interrupter(std::move(interrupter)); }
    const FluidSolver& solver() const { return m_solver; }
    FluidSolver& solver() { return m_solver; }

private:
    void solve(uint64_t max_steps, uint64_t average_steps);

    FluidWindParams m_params;
    FluidSolver m_solver;
    bool m_initial_solve_pending = false;
    uint64_t m_changed_since_solve = 0;
};

/// Domain face -> name ("x_min", ...), and the parsers used by the bindings.
/// @throw std::invalid_argument on an unknown name
Face parse_face(const std::string& name);
BoundaryKind parse_boundary_kind(const std::string& name);
AdvectionScheme parse_advection(const std::string& name);
Preconditioner parse_preconditioner(const std::string& name);

} // namespace snowpipe
