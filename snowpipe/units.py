"""Conversions between a stage's frame and the simulation frame.

The native core always works in metres, right-handed, Z up (gravity = -Z). A stage may be
Y-up or Z-up in any ``metersPerUnit``; these helpers are the only place that knows how to
go between the two, so ingest (stage -> sim) and publish (sim -> stage) stay exact inverses.
"""
from __future__ import annotations

import numpy as np

# Y-up to Z-up is a +90 degree rotation about X: (x, y, z) -> (x, -z, y).
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def stage_rotation(up_axis: str) -> np.ndarray:
    """3x3 rotation taking stage axes to sim axes (column vectors: ``sim = R @ stage``)."""
    if up_axis == "Z":
        return np.eye(3)
    if up_axis == "Y":
        return _Y_UP_TO_Z_UP.copy()
    raise ValueError(f"upAxis must be 'Y' or 'Z', got {up_axis!r}")


def stage_to_sim_matrix(up_axis: str, meters_per_unit: float) -> np.ndarray:
    """4x4 matrix (column-vector convention) from stage units/axes to sim metres, Z up."""
    m = np.eye(4)
    m[:3, :3] = stage_rotation(up_axis) * float(meters_per_unit)
    return m


def sim_to_stage_matrix(up_axis: str, meters_per_unit: float) -> np.ndarray:
    """4x4 matrix from sim metres (Z up) to stage units and axes: what the VDB grids carry."""
    return np.linalg.inv(stage_to_sim_matrix(up_axis, meters_per_unit))


def stage_to_sim(points: np.ndarray, up_axis: str, meters_per_unit: float) -> np.ndarray:
    """(N,3) stage-space points -> (N,3) float64 sim-space metres."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return (p @ stage_rotation(up_axis).T) * float(meters_per_unit)


def sim_to_stage(points: np.ndarray, up_axis: str, meters_per_unit: float) -> np.ndarray:
    """(N,3) sim-space metres -> (N,3) float64 stage-space points (inverse of stage_to_sim)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return (p @ stage_rotation(up_axis)) / float(meters_per_unit)


def sim_to_stage_vectors(vectors: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotate directions (normals, velocities) from sim to stage axes; no scaling."""
    v = np.asarray(vectors, dtype=np.float64).reshape(-1, 3)
    return v @ stage_rotation(up_axis)
