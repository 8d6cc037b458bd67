"""Drifting snow (saltation), beyond the paper: the shot's ``[drift]`` settings for the native
core (``native/drift.h``), each frame's record for ``stats.json`` and its top-view map.

Hinks & Museth 2009 keep snow where it lands, and packages that fall through a steady wind cannot
build the lee drifts seen around buildings. Those come from saltation: where the wind's friction
velocity u* exceeds a threshold u*t, landed snow is picked up, hops along the surface in a
layer a few centimetres high and drops where u* falls again (Feldman & O'Brien 2002 model that
redistribution for graphics). The native pass, once per frame after the packages have landed:

* u* from the near-surface wind by the log law, u* = 0.41 U(z) / ln(z / z0), z0 =
  ``drift.roughness_m``; the fluid's inflow should then be a log profile too (``wind.profile =
  "log"``), or u* near the ground is wrong;
* u*t from Li & Pomeroy 1997's dry-snow threshold wind U_t10 = 9.43 + 0.18 T + 0.0033 T^2 (m/s
  at 10 m, T in degrees C), about 0.33 m/s at -5 C; fresh snow moves at 0.15-0.20 m/s (Oikawa et
  al.'s wind scoop around a 1 m cube above about 4 m/s), set by
  ``drift.threshold_friction_velocity_mps``;
* erosion A_ero rho_s u* (1 - u*t^2/u*^2) (kg m^-2 s^-1, Tominaga et al. 2011's form),
  deposition q / L, relaxing the saltation flux q to Pomeroy & Gray 1990's equilibrium Q(u*) =
  0.68 rho_a u*t (u*^2 - u*t^2) / (g u*) (kg m^-1 s^-1); the layer is Pomeroy & Male 1992's h =
  0.08436 u*^1.27 m high, so a one-voxel step up is a wall;
* the storm lasts ``drift.storm_duration_s``, split evenly over the frames, which turns the
  rates into a depth change (D - E) dt / rho_s; the snow then obeys theta_AOR as in the core and
  the wind is re-solved over the new surface.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from snowpipe.exceptions import OutputError
from snowpipe.publish.layout import drift_png_path


def threshold_friction_velocity(cfg: Any, native: Any) -> float:
    """u*t in m/s: ``drift.threshold_friction_velocity_mps``, or Li & Pomeroy 1997's dry-snow value
    at ``snow.temperature_c`` through the log law with ``drift.roughness_m``."""
    given = cfg.drift.threshold_friction_velocity_mps
    if given is not None:
        return float(given)
    return float(native.li_pomeroy_threshold(cfg.snow.temperature_c, cfg.drift.roughness_m))


def drift_settings(cfg: Any, native: Any) -> Any:
    """The native ``DriftSettings`` of ``cfg`` (SI units); disabled for ``drift.mode = "none"``."""
    d = native.DriftSettings()
    d.enabled = cfg.drift.mode == "saltation"
    d.threshold_friction_velocity_mps = threshold_friction_velocity(cfg, native)
    d.roughness_m = cfg.drift.roughness_m
    d.erosion_coefficient = cfg.drift.erosion_coefficient
    d.snow_density_kgm3 = cfg.drift.snow_density_kgm3
    d.air_density_kgm3 = float(native.air_density(cfg.snow.temperature_c))
    first, last = cfg.shot.frames
    d.frame_duration_s = cfg.drift.storm_duration_s / (last - first + 1)
    d.uniform_wind_height_m = cfg.wind.reference_height_m
    return d


def drift_record(d: dict[str, Any], accounting: dict[str, Any], threshold_mps: float) -> dict[str, Any]:
    """``stats.json``'s ``drift`` block of a frame: what saltation eroded, redeposited, let in at
    the inflow and carried out (m^3 of snow at ``drift.snow_density_kgm3``; eroded + inflow =
    deposited + in_transit + outflow), what the grid gained by it, and the u* range against u*t.
    ``d``: the simulation's ``last_drift()``; ``accounting``: its ``accounting()``."""
    record = {key: d[key] for key in ("active", "eroded_m3", "deposited_m3", "inflow_m3", "outflow_m3",
                                      "in_transit_m3", "applied_m3", "iterations")}
    record["friction_velocity_mps"] = {"min": d["u_star_min_mps"], "max": d["u_star_max_mps"],
                                       "threshold": float(threshold_mps)}
    record["drifted_total_m3"] = accounting["volume_drifted"]
    return record


def write_drift_png(out_dir: Path | str, frame: int, d: dict[str, Any]) -> Path | None:
    """``OUT/drift/drift.NNNN.png``: the frame's change in snow depth by drift, top view (+x right,
    +y up), on the diverging map shared with the compare page (``render.colormap``); None when
    the frame had no drift (below the threshold). ``d``: the simulation's ``last_drift()`` of
    that frame (taken before the next frame runs). @throw OutputError when it cannot be written."""
    from render import colormap
    from render.errors import RenderError

    change = np.asarray(d["depth_change_m"])
    if not d["active"] or change.size == 0:
        return None
    path = drift_png_path(out_dir, frame)
    try:
        # Native rows run along +y; the map's row 0 is the largest y.
        return colormap.write_depth_change_png(np.flipud(change), path,
                                                title=f"drift, frame {int(frame)}: change in snow depth")
    except RenderError as exc:
        raise OutputError(f"{path}: cannot write the drift map ({exc})") from None
