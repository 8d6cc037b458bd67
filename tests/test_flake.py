"""Snowflake (wind package) motion, paper 4.2 / [MMAL05]: quadratic drag toward the air velocity.

Analytic references: released from rest in still air, v(t) = v_t tanh(g t / v_t); in a uniform
horizontal wind U the horizontal velocity relaxes to U.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from snowpipe import _native
from snowpipe import wind
from snowpipe.exceptions import ConfigError

G = 9.81


@pytest.mark.parametrize("t", [0.1, 0.2, 1.0])
def test01_still_air_fall_matches_tanh(t):
    dt = 1e-4
    steps = int(round(t / dt))
    traj = _native.flake_trajectory(1.0, (0.0, 0.0, 0.0), dt, steps, 0, 0.0)
    assert traj.shape == (steps + 1, 2, 3)
    fall = -traj[-1, 1, 2]
    exact = 1.0 * np.tanh(G * t / 1.0)
    assert abs(fall - exact) < 0.01 * exact, (fall, exact)
    assert np.allclose(traj[:, :, :2], 0.0)  # no horizontal motion in still air
    assert wind.still_air_fall_speed(t) == pytest.approx(exact)


def test02_fall_speed_sets_the_terminal_speed():
    for vt in (0.5, 1.0, 2.0):
        traj = _native.flake_trajectory(vt, (0.0, 0.0, 0.0), 1e-3, 5000, 0, 0.0)
        v = -traj[:, 1, 2]
        assert v[-1] == pytest.approx(vt, rel=1e-6)
        assert np.all(np.diff(v) >= -1e-12) and v.max() <= vt * (1 + 1e-9)  # monotone, no overshoot


def test03_uniform_wind_horizontal_speed_relaxes_to_wind():
    """The lag w = U - v_x obeys dw/dt = -k |u - v| w, k = g / v_t^2, and |u - v| lies between w
    (no fall speed yet) and w + v_t (|v_z| <= v_t: test02). So w falls to 0.01 U no sooner than
    under k (w + v_t) w, t = ln((0.04 / 1.04) / (4 / 5)) / (-k v_t) = 0.309 s, and no later than
    under k w^2, t = 99 / (k U) = 2.52 s."""
    U = 4.0
    dt = 1e-3
    traj = _native.flake_trajectory(1.0, (U, 0.0, 0.0), dt, 5000, 0, 0.0)
    vx = traj[:, 1, 0]
    reached = np.argmax(vx >= 0.99 * U)
    assert vx[-1] >= 0.99 * U and vx.max() <= U * (1 + 1e-9)
    k = G / 1.0**2
    fastest = math.log((0.01 * U / (0.01 * U + 1.0)) / (U / (U + 1.0))) / (-k * 1.0)
    slowest = 99.0 / (k * U)
    assert fastest <= reached * dt <= slowest, (fastest, reached * dt, slowest)
    assert traj[-1, 1, 2] == pytest.approx(-1.0, rel=1e-3)  # still falls at v_t
    assert np.allclose(traj[:, 1, 1], 0.0)


def test04_flutter_is_a_small_seeded_circle():
    A = 0.05
    a = _native.flake_trajectory(1.0, (0.0, 0.0, 0.0), 1e-3, 4000, 7, A)
    b = _native.flake_trajectory(1.0, (0.0, 0.0, 0.0), 1e-3, 4000, 7, A)
    c = _native.flake_trajectory(1.0, (0.0, 0.0, 0.0), 1e-3, 4000, 8, A)
    still = _native.flake_trajectory(1.0, (0.0, 0.0, 0.0), 1e-3, 4000, 7, 0.0)
    assert np.array_equal(a, b)  # deterministic per seed
    assert not np.allclose(a[:, 0, :2], c[:, 0, :2])  # another seed, another phase/frequency
    r = np.linalg.norm(a[:, 0, :2], axis=1)
    assert r.max() <= 2 * A * 1.01 and r.max() > 0.5 * A  # stays on a circle through the origin
    assert np.allclose(a[:, 1], still[:, 1])  # flutter never feeds back into the drag
    assert np.allclose(a[:, 0, 2], still[:, 0, 2])


def test05_max_dt_bounds():
    # Still air, no cell size: the drag bound 0.5 v_t / g.
    assert wind.flake_max_dt(1.0, (0, 0, 0)) == pytest.approx(0.5 / G)
    # The package radius bounds the distance per step.
    assert wind.flake_max_dt(1.0, (3.0, 0, 0), max_distance=0.01) == pytest.approx(0.01 / 4.0)
    # The CFL number bounds the step by the wind's cell size.
    assert wind.flake_max_dt(1.0, (3.0, 0, 0), cell_size=0.02) == pytest.approx(0.02 / 4.0)
    assert wind.flake_max_dt(1.0, (3.0, 0, 0), cell_size=0.02, cfl=0.5) == pytest.approx(0.01 / 4.0)
    # In a wind, the drag bound 0.5 / (k (U + v_t)) with k = g / v_t^2.
    assert wind.flake_max_dt(1.0, (3.0, 0, 0), cell_size=1.0) == pytest.approx(0.5 / (G * 4.0))


def test06_euler_at_max_dt_is_stable():
    dt = wind.flake_max_dt(1.0, (6.0, 0.0, 0.0))
    traj = wind.flake_trajectory(1.0, (6.0, 0.0, 0.0), dt, 400)
    v = traj[:, 1]
    assert np.all(np.isfinite(v))
    assert v[-1, 0] == pytest.approx(6.0, rel=1e-3) and v[-1, 2] == pytest.approx(-1.0, rel=1e-2)
    assert v[:, 0].max() <= 6.0 * 1.05


def test07_wrapper_checks_inputs():
    with pytest.raises(ConfigError, match="snow.fall_speed_mps"):
        wind.flake_trajectory(0.0, (0, 0, 0), 1e-3, 10)
    with pytest.raises(ConfigError, match="wind_velocity"):
        wind.flake_trajectory(1.0, (0, 0), 1e-3, 10)
