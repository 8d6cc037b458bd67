"""Wind for snow transport: ``wind.mode = "fluid"`` (paper 4, [Sta99]) and flake motion (4.2).

Typed wrappers over the native core (reached through ``snowpipe.core``): they check inputs (raising
``ConfigError`` that names the offending key) and convert arrays, so the native classes only ever
see well-formed data.

Frames and units: the simulation frame (metres, right-handed, Z up, gravity along -Z), m/s,
seconds. Points cross as ``(N, 3)`` float32 arrays.
"""
from __future__ import annotations

import math
from typing import Any, Literal, Sequence, TypedDict

import numpy as np

from snowpipe import units
from snowpipe.core import native
from snowpipe.exceptions import ConfigError

Advection = Literal["semi_lagrangian", "maccormack", "bfecc"]
PreconditionerName = Literal["multigrid", "mic0", "jacobi"]
FaceName = Literal["x_min", "x_max", "y_min", "y_max", "z_min", "z_max"]
BoundaryKindName = Literal["velocity", "wall", "inflow", "slip", "outflow"]

ADVECTION_SCHEMES = ("semi_lagrangian", "maccormack", "bfecc")
PRECONDITIONERS = ("multigrid", "mic0", "jacobi")
FACES = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")
BOUNDARY_KINDS = ("velocity", "wall", "inflow", "slip", "outflow")

AIR_VISCOSITY_M2PS = 1.5e-5
GRAVITY_MPS2 = 9.81


class FluidStats(TypedDict):
    """Counters of a fluid solve (``FluidSolver.stats()`` / ``FluidWind.stats()``)."""

    steps: int
    steady_steps: int
    steady_solves: int
    steady_converged: bool
    steady_change: float
    resolves: int
    averaged_steps: int
    pressure_iterations: int
    pressure_residual: float
    pressure_converged: bool
    pressure_iterations_total: int
    max_divergence: float
    last_dt: float
    fluid_cells: int
    solid_cells: int
    reclassified_cells: int
    projections_only: int


def _vec3(value: Sequence[float], key: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{key} must be three finite numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _choice(value: str, allowed: Sequence[str], key: str) -> str:
    if value not in allowed:
        raise ConfigError(f"{key} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def _positive(value: float, key: str, *, allow_zero: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        raise ConfigError(f"{key} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def _points(points: Any) -> np.ndarray:
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    return p


def _dense_phi(phi: Any, key: str) -> np.ndarray:
    arr = np.ascontiguousarray(np.asarray(phi, dtype=np.float32))
    if arr.ndim != 3 or min(arr.shape) < 1:
        raise ConfigError(f"{key} must be a 3D array of signed distances, got shape {arr.shape}")
    return arr


def _settings(viscosity: float, advection: str, vorticity_epsilon: float, cfl: float,
              preconditioner: str, pressure_tolerance: float, pressure_max_iterations: int,
              grain_size: int) -> dict[str, Any]:
    return {
        "viscosity": _positive(viscosity, "wind.viscosity_m2ps", allow_zero=True),
        "advection": _choice(advection, ADVECTION_SCHEMES, "wind.advection"),
        "vorticity_epsilon": _positive(vorticity_epsilon, "wind.vorticity_epsilon", allow_zero=True),
        "cfl": _positive(cfl, "wind.cfl"),
        "preconditioner": _choice(preconditioner, PRECONDITIONERS, "wind.preconditioner"),
        "pressure_tolerance": _positive(pressure_tolerance, "wind.pressure_tolerance"),
        "pressure_max_iterations": int(pressure_max_iterations),
        "grain_size": int(grain_size),
    }


class _FluidGrid:
    """The grid geometry both wrappers report, read from the native object in ``_grid``."""

    _grid: Any

    @property
    def dims(self) -> tuple[int, int, int]:
        return tuple(self._grid.dims)  # type: ignore[return-value]

    @property
    def cell_size(self) -> float:
        return float(self._grid.cell_size)

    @property
    def origin(self) -> tuple[float, float, float]:
        return tuple(self._grid.origin)  # type: ignore[return-value]

    @property
    def domain_max(self) -> tuple[float, float, float]:
        return tuple(self._grid.domain_max)  # type: ignore[return-value]

    @property
    def max_speed(self) -> float:
        return float(self._grid.max_speed)


class FluidSolver(_FluidGrid):
    """A Stam stable-fluids solver on a MAC grid of cubic cells (``native/fluid.h``).

    ``origin``: minimum corner, metres; ``cell_size``: metres; ``dims``: cells per axis. Every face
    starts as a no-slip wall; ``set_boundary`` changes them. ``nz = 1`` with slip z faces is 2D.
    """

    def __init__(self, origin: Sequence[float], cell_size: float, dims: Sequence[int], *,
                 viscosity: float = AIR_VISCOSITY_M2PS, advection: Advection = "semi_lagrangian",
                 vorticity_epsilon: float = 0.0, cfl: float = 1.0,
                 preconditioner: PreconditionerName = "multigrid", pressure_tolerance: float = 1e-6,
                 pressure_max_iterations: int = 1000, grain_size: int = 1) -> None:
        d = tuple(int(x) for x in dims)
        if len(d) != 3 or min(d) < 1:
            raise ConfigError(f"dims must be three integers >= 1, got {dims!r}")
        self._s = self._grid = native().FluidSolver(
            _vec3(origin, "origin"), _positive(cell_size, "cell_size"), d,
            **_settings(viscosity, advection, vorticity_epsilon, cfl, preconditioner,
                        pressure_tolerance, pressure_max_iterations, grain_size))

    def set_boundary(self, face: FaceName, kind: BoundaryKindName,
                     velocity: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """``velocity`` (Dirichlet; zero = no-slip wall, tangential = moving lid, normal = inflow),
        ``slip`` or ``outflow`` on one face; ``velocity`` in m/s."""
        self._s.set_boundary(_choice(face, FACES, "face"), _choice(kind, BOUNDARY_KINDS, "kind"),
                             _vec3(velocity, "velocity"))

    def set_solid_mask(self, mask: Any) -> int:
        """Solid cells from a bool ``(nx, ny, nz)`` array; returns how many cells changed class."""
        m = np.ascontiguousarray(np.asarray(mask, dtype=bool))
        if m.shape != self.dims:
            raise ConfigError(f"solid mask must have shape {self.dims}, got {m.shape}")
        return int(self._s.set_solid_mask(m))

    def set_solid_boxes(self, boxes: Any) -> int:
        """Solid where a cell centre lies in any ``(xmin, ymin, zmin, xmax, ymax, zmax)`` box (metres)."""
        b = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 6))
        return int(self._s.set_solid_boxes(b))

    def classify_solids(self, phi: Any, phi_origin: Sequence[float], phi_voxel_size: float) -> int:
        """Solid where phi < 0 at the cell centre; ``phi`` is dense, voxel (i, j, k) at
        ``phi_origin + phi_voxel_size * (i, j, k)``. Returns how many cells changed class."""
        return int(self._s.classify_solids(_dense_phi(phi, "phi"), _vec3(phi_origin, "phi_origin"),
                                           _positive(phi_voxel_size, "phi_voxel_size")))

    def solid_mask(self) -> np.ndarray:
        return self._s.solid_mask()

    def fill_velocity(self, velocity: Sequence[float]) -> None:
        self._s.fill_velocity(_vec3(velocity, "velocity"))

    def max_stable_dt(self) -> float:
        return float(self._s.max_stable_dt())

    def step(self, dt: float = 0.0) -> float:
        """One step of ``dt`` seconds (0: the automatic CFL/viscous step); returns the dt used."""
        return float(self._s.step(float(dt)))

    def solve_steady(self, tolerance: float = 1e-4, max_steps: int = 10000) -> bool:
        """Step until the relative change per flow-through time is below ``tolerance``."""
        return bool(self._s.solve_steady(_positive(tolerance, "tolerance"), int(max_steps)))

    def project(self) -> None:
        self._s.project()

    def average(self, steps: int) -> int:
        """Step ``steps`` times and keep the time-mean field (an unsteady flow's mean flow)."""
        return int(self._s.average(int(steps)))

    def velocity_grid(self) -> np.ndarray:
        """Cell-centred velocity, ``(nx, ny, nz, 3)`` float32, m/s."""
        return self._s.velocity_grid()

    def sample(self, points: Any) -> np.ndarray:
        """Trilinear velocity (m/s) at ``(N, 3)`` points (metres), clamped to the domain."""
        return self._s.sample(_points(points))

    def stats(self) -> FluidStats:
        return self._s.stats()


class FluidWind(_FluidGrid):
    """``wind.mode = "fluid"``: the steady wind over the scene, solved at construction (with
    ``phi``) or at the first ``update_solids``. A solve that does not converge within its step
    cap (an unsteady wake) keeps the mean flow over ``average_steps`` further steps
    (``resolve_average_steps`` after a re-solve).

    The inflow and side faces carry the global ``wind`` (m/s), the faces it leaves through are open,
    the ground (``domain_min`` z) is a wall, and outside the domain the wind is the global wind.
    ``resolution`` (``wind.fluid_resolution``) cells span the largest horizontal extent.
    """

    def __init__(self, domain_min: Sequence[float], domain_max: Sequence[float], wind: Sequence[float],
                 *, resolution: int = 64, viscosity: float = AIR_VISCOSITY_M2PS,
                 advection: Advection = "semi_lagrangian", vorticity_epsilon: float = 0.0,
                 cfl: float = 1.0, preconditioner: PreconditionerName = "multigrid",
                 pressure_tolerance: float = 1e-6, pressure_max_iterations: int = 1000,
                 grain_size: int = 1, steady_tolerance: float = 1e-3, max_steady_steps: int = 1000,
                 resolve_max_steps: int = 150, average_steps: int = 200,
                 resolve_average_steps: int = 50, ground_slip: bool = False,
                 resolve_min_changed_cells: int = 1, classify_hysteresis_voxels: float = 0.0,
                 profile_roughness_m: float = 0.0, profile_reference_height_m: float = 10.0,
                 phi: Any = None,
                 phi_origin: Sequence[float] = (0.0, 0.0, 0.0), phi_voxel_size: float = 1.0) -> None:
        lo = _vec3(domain_min, "domain_min")
        hi = _vec3(domain_max, "domain_max")
        if any(h <= l for l, h in zip(lo, hi)):
            raise ConfigError(f"domain_max {hi} must exceed domain_min {lo} on every axis")
        if int(resolution) != resolution or int(resolution) < 2:
            raise ConfigError(f"wind.fluid_resolution must be an integer >= 2, got {resolution!r}")
        dense = None if phi is None else _dense_phi(phi, "phi")
        self._w = self._grid = native().FluidWind(
            lo, hi, _vec3(wind, "wind.velocity_mps"), resolution=int(resolution),
            **_settings(viscosity, advection, vorticity_epsilon, cfl, preconditioner,
                        pressure_tolerance, pressure_max_iterations, grain_size),
            steady_tolerance=_positive(steady_tolerance, "wind.steady_tolerance"),
            max_steady_steps=int(max_steady_steps), resolve_max_steps=int(resolve_max_steps),
            average_steps=int(average_steps), resolve_average_steps=int(resolve_average_steps),
            ground_slip=bool(ground_slip), resolve_min_changed_cells=max(1, int(resolve_min_changed_cells)),
            classify_hysteresis_voxels=_positive(classify_hysteresis_voxels, "classify_hysteresis_voxels",
                                                 allow_zero=True),
            profile_roughness_m=_positive(profile_roughness_m, "drift.roughness_m", allow_zero=True),
            profile_reference_height_m=_positive(profile_reference_height_m, "wind.reference_height_m"),
            phi=dense, phi_origin=_vec3(phi_origin, "phi_origin"),
            phi_voxel_size=_positive(phi_voxel_size, "phi_voxel_size"))

    @property
    def native(self) -> Any:
        """The ``snowpipe._native.FluidWind`` behind this wrapper."""
        return self._w

    @property
    def initial_solve_pending(self) -> bool:
        """True until the first ``update_solids`` when built without ``phi``."""
        return bool(self._w.initial_solve_pending)

    def update_solids(self, phi: Any, phi_origin: Sequence[float], phi_voxel_size: float) -> int:
        """Re-classify against a dense phi_dynamic; re-solves when any cell changed class.
        Returns the number of changed cells."""
        return int(self._w.update_solids(_dense_phi(phi, "phi"), _vec3(phi_origin, "phi_origin"),
                                         _positive(phi_voxel_size, "phi_voxel_size")))

    def sample(self, points: Any) -> np.ndarray:
        """Wind (m/s) at ``(N, 3)`` points (metres); the global wind outside the domain."""
        return self._w.sample(_points(points))

    def velocity_grid(self) -> np.ndarray:
        return self._w.velocity_grid()

    def solid_mask(self) -> np.ndarray:
        return self._w.solid_mask()

    def stats(self) -> FluidStats:
        return self._w.stats()


#: Margin of the fluid domain around the scene, as a fraction of its largest extent, height
#: included (a tall tower's wake needs room too), on each side; the top margin is the larger of
#: that and half the scene height.
DOMAIN_MARGIN = 0.25


def fluid_domain(scene_min: Sequence[float], scene_max: Sequence[float],
                 margin: float = DOMAIN_MARGIN) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The fluid domain (min, max corners, sim metres) that fully contains a scene (paper 4).

    The bottom is the scene's lowest point (the ground wall); the sides and top get a margin so
    inflow, outflow and the wake are not squeezed against the scene.
    """
    lo = np.asarray(_vec3(scene_min, "scene_min"))
    hi = np.asarray(_vec3(scene_max, "scene_max"))
    ext = np.maximum(hi - lo, 0.0)
    largest = max(float(ext[0]), float(ext[1]), float(ext[2]), 1e-3)
    m = float(margin) * largest
    top = max(m, 0.5 * float(ext[2]))
    dmin = (float(lo[0] - m), float(lo[1] - m), float(lo[2]))
    dmax = (float(hi[0] + m), float(hi[1] + m), float(hi[2] + top))
    return dmin, dmax


#: Shot solves (make_fluid_wind). Semi-Lagrangian advection is unconditionally stable, so the
#: steps are CFL 2. At air viscosity a building's wake is unsteady and never meets the steady
#: tolerance, so the step caps, not convergence, set the cost: the initial solve runs about 4
#: flow-through times (the mean flow is established after 2-3) and then averages ~1.5; a
#: re-solve (warm-started: the snow changed a few cells) runs a fraction of one.
SHOT_CFL = 2.0
SHOT_MAX_STEADY_STEPS = 300
SHOT_AVERAGE_STEPS = 100
SHOT_RESOLVE_MAX_STEPS = 60
SHOT_RESOLVE_AVERAGE_STEPS = 30
SHOT_PRESSURE_TOLERANCE = 1e-5
#: Re-solve once this fraction of the domain's cells changed class since the last solve (at
#: least 64 cells); smaller changes only project (their faces are walls at once).
SHOT_RESOLVE_FRACTION = 0.002
#: Classification hysteresis, in phi voxels. A ground sheet's top can sit exactly on the first row
#: of fluid cell centres (fig12_buildings: sheet top 1.5 level-set voxels up = half a fluid cell),
#: where renormalization noise flipped thousands of cells per frame and forced a re-solve each.
#: Off: with 0.25 the fig12 test setup (level set 64, fluid 32) once hung in its 4th frame. A
#: likely cause is fixed (a remainder whose propagations gained nothing cycled between sites
#: with its step count reset each time) and that setup now finishes, but the option has had no
#: other testing. The re-solve threshold and the once-per-frame classification already remove
#: most re-solves.
SHOT_CLASSIFY_HYSTERESIS_VOXELS = 0.0


def make_fluid_wind(cfg: Any, geometry: Any, wind_sim: Sequence[float]) -> Any:
    """``wind.mode = "fluid"`` for a shot: the native ``FluidWind`` (a ``WindField``) over the scene.

    ``cfg``: the ShotConfig (its ``wind`` section); ``geometry``: the SceneGeometry (sim frame);
    ``wind_sim``: the global wind in the sim frame, m/s; with ``wind.profile = "log"`` it is the wind
    at ``wind.reference_height_m`` above the scene's floor, and the inflow, sides and top carry the
    atmospheric boundary layer's log law with roughness ``drift.roughness_m``, which saltation
    needs for the right u* near the ground (drift.h). The scene's solids come with the first
    ``update_solids(phi_dynamic)`` the simulation makes, which also runs the initial steady solve.
    Step caps and the re-solve threshold are the ``SHOT_*`` constants above.
    """
    w = cfg.wind
    dmin, dmax = fluid_domain(*geometry.bounds())
    resolution = w.fluid_resolution
    cells = fluid_cell_count(dmin, dmax, resolution)
    return FluidWind(
        dmin, dmax, wind_sim, resolution=resolution, viscosity=w.viscosity_m2ps,
        advection=w.advection, vorticity_epsilon=w.vorticity_confinement, cfl=SHOT_CFL,
        pressure_tolerance=SHOT_PRESSURE_TOLERANCE, max_steady_steps=SHOT_MAX_STEADY_STEPS,
        average_steps=SHOT_AVERAGE_STEPS, resolve_max_steps=SHOT_RESOLVE_MAX_STEPS,
        resolve_average_steps=SHOT_RESOLVE_AVERAGE_STEPS,
        resolve_min_changed_cells=max(64, int(SHOT_RESOLVE_FRACTION * cells)),
        classify_hysteresis_voxels=SHOT_CLASSIFY_HYSTERESIS_VOXELS,
        profile_roughness_m=cfg.drift.roughness_m if w.profile == "log" else 0.0,
        profile_reference_height_m=w.reference_height_m).native


def fluid_cell_count(domain_min: Sequence[float], domain_max: Sequence[float], resolution: int) -> int:
    """Cells of the fluid grid over a domain (``fluid_domain``'s corners, metres) when
    ``resolution`` cells span its largest horizontal extent, as the native solver sizes it."""
    ext = np.asarray(domain_max, dtype=float) - np.asarray(domain_min, dtype=float)
    h = max(float(ext[0]), float(ext[1])) / max(int(resolution), 1)
    return int(np.prod(np.ceil(ext / h - 1e-9)))


def global_wind_sim(cfg: Any, up_axis: str) -> np.ndarray:
    """The shot's far-field wind, ``wind.velocity_mps`` (stage axes, m/s), in the sim frame; zero
    for ``wind.mode = "none"``. ``cfg``: the ShotConfig; ``up_axis``: the stage's, "Y" or "Z"."""
    if cfg.wind.mode == "none":
        return np.zeros(3)
    return units.stage_rotation(up_axis) @ np.asarray(cfg.wind.velocity_mps, dtype=float)


def is_fluid(wind: Any) -> bool:
    """True for the native ``FluidWind`` a ``wind.mode = "fluid"`` shot traces through."""
    return isinstance(wind, native().FluidWind)


def wind_stats(wind: Any) -> FluidStats | None:
    """``FluidWind.stats()`` for stats.json (initial solve, re-solves, pressure residuals), or
    None for a wind without a solver (``ConstantWind``)."""
    stats = getattr(wind, "stats", None)
    return None if stats is None else dict(stats())  # type: ignore[return-value]


def still_air_fall_speed(t: Any, fall_speed: float = 1.0, gravity: float = GRAVITY_MPS2) -> Any:
    """Analytic fall speed (m/s, positive down) of a flake released from rest in still air under
    quadratic drag with terminal speed ``fall_speed``: ``v_t tanh(g t / v_t)``."""
    return fall_speed * np.tanh(gravity * np.asarray(t, dtype=np.float64) / fall_speed)


def flake_trajectory(fall_speed: float, wind_velocity: Sequence[float], dt: float, steps: int,
                     seed: int = 0, flutter: float = 0.0) -> np.ndarray:
    """Euler-step one flake from rest at the origin through a uniform wind.

    ``fall_speed``: ``snow.fall_speed_mps``; ``flutter``: lift-circle radius in metres (0 = off).
    Returns ``(steps + 1, 2, 3)`` float64: ``[:, 0]`` positions (m), ``[:, 1]`` velocities (m/s).
    """
    n = int(steps)
    if n < 0:
        raise ConfigError(f"steps must be >= 0, got {steps!r}")
    return native().flake_trajectory(_positive(fall_speed, "snow.fall_speed_mps"),
                                      _vec3(wind_velocity, "wind_velocity"), _positive(dt, "dt"), n,
                                      int(seed), _positive(flutter, "flutter", allow_zero=True))


def flake_max_dt(fall_speed: float, wind_velocity: Sequence[float], *, cell_size: float = math.inf,
                 max_distance: float = math.inf, flutter: float = 0.0, cfl: float = 1.0) -> float:
    """The native ``flake_max_dt`` for a uniform wind with the given cell size (seconds)."""
    return float(native().flake_max_dt(_positive(fall_speed, "snow.fall_speed_mps"),
                                        _vec3(wind_velocity, "wind_velocity"), float(cell_size),
                                        float(max_distance), float(flutter), float(cfl)))
