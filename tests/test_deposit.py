"""Paper 4.1 and 4.5: angle of repose, shape function, stable height and V_s."""
from __future__ import annotations

import math

import numpy as np
import pytest

from snowpipe import _native
from snowpipe.deposit_math import angle_of_repose
from snowpipe.exceptions import ConfigError

# Values from the issue, computed by hand from the paper's two-branch formula.
AOR_TABLE = [(-35, 37.072), (-20, 34.491), (-10, 28.787), (-8, 24.604), (-5, 15.378),
             (-3, 9.227), (-2, 6.151), (0, 0.000)]


@pytest.mark.parametrize("temperature, expected", AOR_TABLE)
def test01_angle_of_repose_table(temperature: float, expected: float) -> None:
    assert angle_of_repose(temperature) == pytest.approx(expected, abs=1e-3)


def test02_angle_of_repose_branches_meet_and_formula() -> None:
    # Both branches at T = -8.5: 50 - 30 * 2.5^-0.25 = 26.1418 (the paper's constant), so the
    # implemented curve is continuous there.
    assert _native.angle_of_repose(-8.5) == pytest.approx(50 - 30 * 2.5 ** -0.25, abs=1e-9)
    assert _native.angle_of_repose(-8.5 + 1e-9) == pytest.approx(_native.angle_of_repose(-8.5 - 1e-9), abs=1e-3)
    assert _native.angle_of_repose(-4.0) == pytest.approx(26.1418 / 8.5 * 4.0, abs=1e-12)


@pytest.mark.parametrize("temperature", [-35.01, 0.5, 10.0, -40.0, float("nan")])
def test03_temperature_outside_range_rejected(temperature: float) -> None:
    with pytest.raises(ConfigError, match=r"\[-35, 0\]"):
        angle_of_repose(temperature)
    with pytest.raises(ValueError):
        _native.angle_of_repose(temperature)


def _solid_of_revolution_volume(h: float, r: float, alpha: float, n: int = 200_000) -> float:
    # V = 2 pi int_0^r F_s(d) d dd, by the midpoint rule on the closed-form F_s.
    d = (np.arange(n) + 0.5) * (r / n)
    p = -(h / (2 * alpha * r * r)) * d * d + h * (1 - alpha / 2)
    line = -(h / r) * d + h
    f = np.where(d <= alpha * r, p, line)
    return float(2 * math.pi * np.sum(f * d) * (r / n))


@pytest.mark.parametrize("alpha", [0.05, 0.25, 0.5, 0.8, 1.0])
def test04_c_alpha_matches_numeric_integration(alpha: float) -> None:
    h, r = 0.07, 0.1
    numeric = _solid_of_revolution_volume(h, r, alpha)
    assert _native.shape_volume(h, r, alpha) == pytest.approx(numeric, rel=1e-6)
    assert _native.shape_volume_coefficient(alpha) * math.pi * h * r * r == pytest.approx(numeric, rel=1e-6)


def test05_c_alpha_tends_to_the_cone() -> None:
    assert _native.shape_volume_coefficient(0.0) == pytest.approx(1 / 3, abs=1e-15)
    assert _native.shape_volume_coefficient(1e-4) == pytest.approx(1 / 3, abs=1e-9)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.8, 1.0])
def test06_shape_function_is_continuous_and_ends_at_zero(alpha: float) -> None:
    h, r = 0.05, 0.1
    a = alpha * r
    assert _native.shape_function(a - 1e-12, h, r, alpha) == pytest.approx(h * (1 - alpha), abs=1e-9)
    assert _native.shape_function(a + 1e-12, h, r, alpha) == pytest.approx(h * (1 - alpha), abs=1e-9)
    assert _native.shape_function(r, h, r, alpha) == pytest.approx(0.0, abs=1e-15)
    assert _native.shape_function(2 * r, h, r, alpha) == 0.0
    assert _native.shape_function(0.0, h, r, alpha) == pytest.approx(h * (1 - alpha / 2))


def test07_stable_height_is_r_tan_psi_clamped() -> None:
    r, aor = 0.1, 15.378
    assert _native.stable_height(aor + 20.0, aor, r) == pytest.approx(r * math.tan(math.radians(20.0)))
    assert _native.stable_height(90.0, aor, r) == pytest.approx(r)  # tan 74.6 deg > 1: clamped
    assert _native.stable_height(aor, aor, r) == 0.0
    assert _native.stable_height(aor - 5.0, aor, r) == 0.0


def test08_steepest_part_of_the_shape_is_exactly_stable() -> None:
    """With h = h_AOR < r, the flank's normal sits exactly at theta_AOR from horizontal.

    Paper 4.5: the flank L(d) has slope h/r = tan(psi) relative to the tangent plane, so on a
    surface at angle theta the flank's normal sits at theta - psi = theta_AOR from horizontal.
    """
    r, aor, theta = 0.1, 15.378, 40.0
    h = _native.stable_height(theta, aor, r)
    psi = math.degrees(math.atan(h / r))
    assert theta - psi == pytest.approx(aor, abs=1e-9)
