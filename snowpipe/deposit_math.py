"""The paper's closed forms (sections 4.1 and 4.5), exposed from the native core with checks."""
from __future__ import annotations

from snowpipe.exceptions import ConfigError


def _core():
    from snowpipe.simulate import native

    return native()


def angle_of_repose(temperature_c: float) -> float:
    """theta_AOR in degrees (paper 4.1); ConfigError outside [-35, 0] degrees C."""
    if not -35.0 <= float(temperature_c) <= 0.0:
        raise ConfigError(f"snow.temperature_c = {temperature_c}: allowed range is [-35, 0] degrees C (paper 4.1)")
    return float(_core().angle_of_repose(float(temperature_c)))


def shape_volume_coefficient(alpha: float) -> float:
    """C_alpha of V_s = pi h r^2 C_alpha (paper 4.5)."""
    return float(_core().shape_volume_coefficient(float(alpha)))


def shape_function(d: float, h: float, r: float, alpha: float) -> float:
    """F_s(d) (paper 4.5)."""
    return float(_core().shape_function(float(d), float(h), float(r), float(alpha)))


def stable_height(theta_deg: float, theta_aor_deg: float, r: float) -> float:
    """h_AOR = r tan(theta - theta_AOR), clamped to [0, r] (paper 4.5)."""
    return float(_core().stable_height(float(theta_deg), float(theta_aor_deg), float(r)))
