"""Retention scenes: analytic test scenes where we know how much snow each surface must keep.

The first, :func:`retention_scene`, is the scene of issue 10's table at exactly its settings:
6 x 6 m of open ground, a 1.5 m block, a board 0.45 m wide and 1.4 m long whose top is 0.45 m
above the ground, and a ball of radius 0.35 m resting on the ground; calm air, -5 C, r_wp 0.1 m,
0.2 m of snowfall, 192 voxels over the 6 m. :func:`measure_retention` reads back the numbers of
that table. ``bench/retention.py`` prints them; ``tests/test_retention.py`` asserts on them.

Sim frame throughout: metres, Z up, the ground's top at z = 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

GROUND_HALF = 3.0     # 6 x 6 m of open ground
GROUND_THICKNESS = 0.2
BLOCK = ((-2.2, -2.2, 0.0), (-0.7, -0.7, 1.5))           # 1.5 m cube
BOARD = ((0.6, -2.2, 0.40), (1.05, -0.8, 0.45))          # 0.45 wide, 1.4 long, top at 0.45 m
BOARD_LEGS = 0.04                                         # square legs at the four corners
BALL_CENTRE, BALL_RADIUS = (-1.3, 1.4, 0.35), 0.35
OPEN_GROUND = ((0.6, 0.6), (2.4, 2.4))                   # far (> 1 m) from every object


@dataclass
class SceneParts:
    """Triangles of a scene and, per part, the index range of its triangles."""
    points: list[np.ndarray] = field(default_factory=list)
    triangles: list[np.ndarray] = field(default_factory=list)
    count: int = 0

    def add(self, points: np.ndarray, triangles: np.ndarray) -> None:
        self.points.append(np.asarray(points, float))
        self.triangles.append(np.asarray(triangles, np.int64) + self.count)
        self.count += len(points)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.points), np.concatenate(self.triangles).astype(np.int32)


def box_mesh(lo: Any, hi: Any) -> tuple[np.ndarray, np.ndarray]:
    """Closed axis-aligned box, outward-wound triangles (sim frame, metres)."""
    from snowpipe.geometry.tessellate import box

    points, triangles = box(1.0)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return (points + 0.5) * (hi - lo) + lo, triangles


def sphere_mesh(centre: Any, radius: float, segments: int = 96, rings: int = 48) -> tuple[np.ndarray, np.ndarray]:
    from snowpipe.geometry.tessellate import sphere

    points, triangles = sphere(radius, segments=segments, rings=rings)
    return points + np.asarray(centre, float), triangles


def ground(parts: SceneParts, half: float = GROUND_HALF) -> None:
    parts.add(*box_mesh((-half, -half, -GROUND_THICKNESS), (half, half, 0.0)))


def board_with_legs(parts: SceneParts, lo: Any = BOARD[0], hi: Any = BOARD[1]) -> None:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    parts.add(*box_mesh(lo, hi))
    for x in (lo[0], hi[0] - BOARD_LEGS):
        for y in (lo[1], hi[1] - BOARD_LEGS):
            parts.add(*box_mesh((x, y, 0.0), (x + BOARD_LEGS, y + BOARD_LEGS, lo[2])))


def retention_scene() -> tuple[np.ndarray, np.ndarray]:
    """The issue-10 table's scene: ground, block, board on legs, ball."""
    parts = SceneParts()
    ground(parts)
    parts.add(*box_mesh(*BLOCK))
    board_with_legs(parts)
    parts.add(*sphere_mesh(BALL_CENTRE, BALL_RADIUS))
    return parts.arrays()


RETENTION_SETTINGS = dict(voxel_size=6.0 / 192, radius=0.1, depth=0.2, temperature=-5.0)


def make_retention_simulation(*, frames: int = 4, voxel_size: float | None = None, **overrides: Any) -> Any:
    """A native SnowSimulation of :func:`retention_scene` at the table's settings."""
    from conftest import make_simulation

    settings = dict(RETENTION_SETTINGS, frames=frames, **overrides)
    if voxel_size is not None:
        settings["voxel_size"] = voxel_size
    points, triangles = retention_scene()
    return make_simulation(points, triangles, **settings)


def _grid(lo: Any, hi: Any, spacing: float) -> np.ndarray:
    xs = np.arange(lo[0] + 0.5 * spacing, hi[0], spacing)
    ys = np.arange(lo[1] + 0.5 * spacing, hi[1], spacing)
    return np.array([[x, y] for x in xs for y in ys])


def column_tops(sim: Any, xy: np.ndarray, z_low: float, z_high: float, width: float) -> np.ndarray:
    """Snow-top height (metres) of columns ``width`` wide centred on ``xy``: the mean of 4 x 4
    point columns inside each, so a column averages over its own area like a probe would."""
    offsets = (np.arange(4) + 0.5) / 4 - 0.5
    sub = np.array([[a, b] for a in offsets for b in offsets]) * width
    pts = (xy[:, None, :] + sub[None, :, :]).reshape(-1, 2)
    tops = np.asarray(sim.phi_dynamic.top_heights(np.ascontiguousarray(pts), float(z_low), float(z_high)))
    return tops.reshape(len(xy), -1).mean(axis=1)


def depths_over(sim: Any, lo: Any, hi: Any, z_low: float, z_high: float, spacing: float) -> np.ndarray:
    """Snow depths (metres) on point columns spaced ``spacing`` over the rectangle lo..hi."""
    from snowpipe.publish.depthmap import column_depths

    return column_depths(sim, _grid(lo, hi, spacing), z_low, z_high)


@dataclass
class Retention:
    open_ground: float          #: mean depth on open ground, m
    open_range: tuple[float, float]
    roof: float                 #: mean depth on the block's roof more than 2 r_wp from its edges, m
    board: float                #: mean depth along the board's middle (its central third of width), m
    under_board: float          #: mean depth on the ground under the board, > r_wp inside its edges, m
    ball_top: float             #: depth over the ball's top (within 0.05 m of the pole), m
    roughness: float            #: std of 2-voxel column tops over open ground / open depth
    coverage: float             #: share of open-ground columns with snow thicker than a tenth of a voxel

    def rows(self) -> list[tuple[str, float]]:
        return [("open ground", self.open_ground), ("block roof", self.roof), ("board", self.board),
                ("under the board", self.under_board), ("top of the ball", self.ball_top),
                ("roughness (std/depth)", self.roughness), ("coverage", self.coverage)]


def measure_retention(sim: Any, package_radius: float = 0.1) -> Retention:
    """The table's numbers for a simulation of :func:`retention_scene`."""
    dx = sim.phi_dynamic.voxel_size
    r = package_radius
    open_d = depths_over(sim, *OPEN_GROUND, -0.5, 1.0, 2 * dx)
    (bx0, by0, _), (bx1, by1, bz1) = BLOCK
    roof = depths_over(sim, (bx0 + 2 * r, by0 + 2 * r), (bx1 - 2 * r, by1 - 2 * r), bz1 - 0.5, bz1 + 1.0, 2 * dx)
    (cx0, cy0, _), (cx1, cy1, cz1) = BOARD
    third = (cx1 - cx0) / 3
    board = depths_over(sim, (cx0 + third, cy0 + 2 * r), (cx1 - third, cy1 - 2 * r), cz1 - 0.02, cz1 + 0.5, dx)
    under = depths_over(sim, (cx0 + r, cy0 + r), (cx1 - r, cy1 - r), -0.5, BOARD[0][2] - 0.1, dx)
    # The ball's top: columns within 0.05 m of its pole, searched from above the ball.
    bcx, bcy, bcz = BALL_CENTRE
    top = depths_over(sim, (bcx - 0.05, bcy - 0.05), (bcx + 0.05, bcy + 0.05), bcz, bcz + BALL_RADIUS + 0.6, dx)
    ground_top = 0.0
    tops = column_tops(sim, _grid(*OPEN_GROUND, 2 * dx), -0.5, 1.0, 2 * dx) - ground_top
    mean_open = float(np.nanmean(open_d))
    return Retention(
        open_ground=mean_open,
        open_range=(float(np.nanmin(open_d)), float(np.nanmax(open_d))),
        roof=float(np.nanmean(roof)), board=float(np.nanmean(board)),
        under_board=float(np.nanmean(under)), ball_top=float(np.nanmean(top)),
        roughness=float(np.nanstd(tops) / mean_open) if mean_open > 0 else float("nan"),
        coverage=float(np.mean(open_d > 0.1 * dx)),
    )
