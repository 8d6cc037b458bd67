"""Paper 4.1 and 4.5: angle of repose, shape function, stable height and V_s."""
from __future__ import annotations

import math

import numpy as np
import pytest

from snowpipe import _native
from snowpipe.core import NativeInputError, angle_of_repose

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
    """The shot schema rejects these first (test_config's INVALID); the core's guard behind it
    reaches Python as a bad-input error (exit 2) through the one gateway, not as a ValueError."""
    with pytest.raises(NativeInputError, match=r"snow\.temperature_c = .*\[-35, 0\]"):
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


# --- SnowDeposition: the conforming, thin, stable deposit --------------------------------------

def _deposition(radius: float, height: float, aor: float = 15.378, alpha: float = 0.8):
    s = _native.DepositSettings()
    s.angle_of_repose_deg, s.package_radius_m, s.deposit_height_m, s.alpha = aor, radius, height, alpha
    return _native.SnowDeposition(s)


def _level_set(points: np.ndarray, triangles: np.ndarray, voxel: float, radius: float):
    half_width = _native.narrow_band_half_width(radius, voxel)
    phi, *_ = _native.scan_convert(np.ascontiguousarray(points, np.float64),
                                     np.ascontiguousarray(triangles, np.int32), voxel, half_width, 1.5 * voxel)
    return phi


def _slab(voxel: float, radius: float):
    from snow_scenes import box_mesh

    return _level_set(*box_mesh((-0.5, -0.5, -0.2), (0.5, 0.5, 0.0)), voxel, radius)


def test09_package_carries_the_shape_volume_of_its_deposit_height() -> None:
    """Paper 4.5 with h = deposit_height_m: V = pi h r^2 C_alpha."""
    d = _deposition(0.1, 0.02)
    assert d.package_volume == pytest.approx(math.pi * 0.02 * 0.01 * _native.shape_volume_coefficient(0.8))


def test10_level_deposit_is_the_shape_function_and_never_more_than_offered() -> None:
    """On level ground a package's deposit is F_s of height h around its site (paper 4.5) and the
    grid gains the package's volume: within 1% (the height search stops there), never above it."""
    voxel, r, h = 1.0 / 64, 0.1, 1.0 / 64
    phi = _slab(voxel, r)
    d = _deposition(r, h)
    before = phi.inside_volume()
    out = d.deposit(phi, (0.013, 0.004, 0.0), d.package_volume)
    assert out["accepted"] and out["propagations"] == 1 and not out["remainder_moves"]
    assert 0.99 * d.package_volume <= out["deposited_m3"] <= d.package_volume
    assert phi.inside_volume() - before == pytest.approx(out["deposited_m3"], rel=1e-6)
    xs = np.linspace(-0.15, 0.15, 121)
    top = np.asarray(phi.top_heights(np.column_stack([xs, np.full_like(xs, 0.004)]), -0.05, 0.2))
    expected = np.array([_native.shape_function(abs(x - 0.013), h, r, 0.8) for x in xs])
    # trilinear interpolation of a shape with kinks at alpha r and r: a few hundredths of a voxel
    assert np.max(np.abs(top - expected)) < 0.1 * voxel


def test11_deposit_on_a_ball_gains_what_it_says() -> None:
    """On a curved surface the conforming deposit raises the surface along its own normal, so the
    grid gains the package's volume (a tangent-plane cap would sit partly inside the ball)."""
    from snow_scenes import sphere_mesh

    voxel, r, h = 1.0 / 96, 0.1, 1.0 / 96
    phi = _level_set(*sphere_mesh((0, 0, 0), 0.35), voxel, r)
    d = _deposition(r, h)
    out = d.deposit(phi, (0.0, 0.0, 0.35), d.package_volume)
    assert out["deposited_m3"] >= 0.99 * d.package_volume


def test12_unstable_site_is_refused_and_a_full_one_sends_the_rest_downhill() -> None:
    """Paper 4.1: a point steeper than 90 - theta_AOR holds nothing. On a slope just inside the
    limit, h_AOR = r tan(theta - theta_AOR) is small, the site fills, and what it cannot hold
    slides on along the surface (never at random)."""
    from snow_scenes import box_mesh
    from conftest import rotate_x

    voxel, r = 1.0 / 64, 0.1
    for tilt, stable in [(80.0, False), (70.0, True)]:  # theta = 10 and 20 deg; theta_AOR 15.4
        points, triangles = box_mesh((-0.5, -0.5, -0.2), (0.5, 0.5, 0.0))
        phi = _level_set(rotate_x(points, tilt), triangles, voxel, r)
        d = _deposition(r, 2 * voxel)
        accepted, x_s, normal, h_aor = d.find_site(phi, tuple(rotate_x(np.array([[0, 0, 0.0]]), tilt)[0]))
        assert accepted == stable
        if stable:
            assert h_aor == pytest.approx(_native.stable_height(math.degrees(math.asin(normal[2])), 15.378, r))
            out = d.deposit(phi, x_s, 10 * d.package_volume)
            assert out["remainder_m3"] > 0 and out["remainder_moves"]
            # it leaves by sliding a footprint radius along the surface before it may settle
            assert out["glide_steps"] == math.ceil(r / voxel)


def test13_level_ground_never_sends_a_remainder_wandering() -> None:
    """Ten packages' snow on one level site: it stacks there, up to what the site holds, and any
    rest is dropped rather than walked in a random direction."""
    voxel, r = 1.0 / 64, 0.1
    phi = _slab(voxel, r)
    d = _deposition(r, voxel)
    out = d.deposit(phi, (0.0, 0.0, 0.0), 10 * d.package_volume)
    assert out["propagations"] >= 2
    assert not out["remainder_moves"]
