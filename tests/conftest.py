"""Shared fixtures: seeded randomness and small analytic scenes for the native core."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(autouse=True)
def cli_logging() -> Iterator[None]:
    """An in-process main() points the snowpipe and render loggers at that test's captured
    stderr; put them back after every test, or a later test's log lines go to a closed stream
    (and, as "--- Logging error ---", into its stderr checks: which test follows which depends on
    how xdist shares them out, so it showed only in a clone without ../shared)."""
    import logging

    loggers = [logging.getLogger(name) for name in ("snowpipe", "render")]
    saved = [(list(lg.handlers), lg.level, lg.propagate) for lg in loggers]
    yield
    for lg, (handlers, level, propagate) in zip(loggers, saved):
        lg.handlers[:], lg.propagate = handlers, propagate
        lg.setLevel(level)  # through setLevel: it clears the loggers' cached levels


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20091)


def box_mesh(lo: Any, hi: Any) -> tuple[np.ndarray, np.ndarray]:
    """Closed axis-aligned box, outward-wound triangles (sim frame, metres)."""
    from snowpipe.geometry.tessellate import box

    points, triangles = box(1.0)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return (points + 0.5) * (hi - lo) + lo, triangles


def sphere_level_set(radius: float, voxel_size: float, half_width: int = 3) -> Any:
    """A level-set sphere centred on the origin (sim frame, metres): a 256 x 128 UV sphere mesh
    scan-converted by the core. Its facets lie within r (1 - cos^2(pi/256)) = 1.5e-4 r of the
    sphere, far under a voxel for the radii the tests use."""
    from snowpipe import _native
    from snowpipe.geometry.tessellate import sphere

    points, triangles = sphere(radius, 256, 128)
    phi, *_ = _native.scan_convert(np.ascontiguousarray(points, np.float64),
                                     np.ascontiguousarray(triangles, np.int32), voxel_size, half_width,
                                     1.5 * voxel_size)
    return phi


def rotate_x(points: np.ndarray, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    m = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return points @ m.T


def make_simulation(points: np.ndarray, triangles: np.ndarray, *, voxel_size: float,
                    radius: float, depth: float, frames: int = 1, temperature: float = -5.0,
                    receive: np.ndarray | None = None, wind: tuple[float, float, float] = (0, 0, 0),
                    seed: int = 1, alpha: float = 0.8, buffer: int = 4096, localized: bool = True) -> Any:
    from snowpipe import _native

    s = _native.SimulationSettings()
    s.voxel_size_m = voxel_size
    s.package_radius_m = radius
    s.snowfall_depth_m = depth
    s.frame_count = frames
    s.temperature_c = temperature
    s.seed = seed
    s.alpha = alpha
    s.propagation_buffer = buffer
    s.localized_renormalization = localized
    if receive is None:
        receive = np.ones(len(triangles), np.uint8)
    return _native.SnowSimulation(s, np.ascontiguousarray(points, np.float64),
                                  np.ascontiguousarray(triangles, np.int32),
                                  np.ascontiguousarray(receive, np.uint8), _native.ConstantWind(*wind))
