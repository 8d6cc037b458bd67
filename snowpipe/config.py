"""Shot configuration: ``shots/<name>/shot.toml`` parsed into frozen, validated dataclasses.

Schema first (OpenTimelineIO style): the dataclass fields below *are* the schema. Each field
carries a spec (type, range or choices, unit) in its metadata and its default, so validation,
defaults, ``to_toml`` and the docs table (``docs/shot-toml.md``) all come from one place.

A file names its layout with ``[shot] schema = N`` (optional, default: the current version).
Older layouts go through the upgrade functions registered with ``@register_upgrade(N)``, each
taking a raw TOML dict of version N to version N + 1, before validation. Every error is one
:class:`~snowpipe.exceptions.ConfigError` line naming the file (or the ``--set`` text), the
dotted key, the value and what is allowed.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import logging
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from snowpipe.config_spec import (REQUIRED, Array, Bool, Choice, Invalid, Text, integer, is_int, real,
                                  spec_field, toml_scalar)
from snowpipe.exceptions import ConfigError
from snowpipe.plumbing.log import held_warnings

log = logging.getLogger(__name__)

CURRENT_SCHEMA = 2
SHOT_FILE = "shot.toml"
#: snow.method: the paper's snow packages, or the exposure preview.
METHODS = ("packages", "exposure")

# Bumped when the payload hashed by config_hash changes shape, so old checkpoints stop matching.
_HASH_FORMAT = 1




# --------------------------------------------------------------------------------------------
# The schema (version 2). Ranges and meanings are documented in docs/shot-toml.md.
# --------------------------------------------------------------------------------------------


MAX_FRAME = 1_000_000


@dataclass(frozen=True)
class ShotSection:
    # Not only dots: the name is the default output folder's, and "." or ".." would put the
    # output in out/ itself or in the working folder. At most 64 characters: it goes into file
    # names (255 bytes) and farm job names (OpenJD allows 128) with snowpipe's own words around it.
    name: str = spec_field(Text(pattern=r"(?=.{1,64}\Z)[A-Za-z0-9_.-]*[A-Za-z0-9_-][A-Za-z0-9_.-]*",
                                pattern_text="[A-Za-z0-9_.-]+, not only dots, at most 64 characters"))
    scene: str = spec_field(Text(pattern=r"[^\x00]+", pattern_text="a non-empty path without NUL characters"))
    # Frames start at 0 or later: `--frames A-B` and farm frame ranges cannot spell negatives.
    # The native core counts frames in a 32-bit int; a million is far beyond any shot.
    frames: tuple[int, int] = spec_field(Array(length=2, item=integer(0, MAX_FRAME), ordered=True), (1, 24))
    # The published layers' timeCodesPerSecond and the movies' frame rate: film and video rates
    # are 12 to 120; past 1000 the buildup movie's hold of each frame (4 s) becomes millions of copies.
    fps: float = spec_field(real(1.0, 1000.0, unit="frames per second"), 24.0)
    # Always CURRENT_SCHEMA after load: older files are upgraded before validation.
    schema: int = spec_field(integer(0, CURRENT_SCHEMA), CURRENT_SCHEMA)


@dataclass(frozen=True)
class SnowSection:
    # The paper's angle-of-repose fit (Fearing) is valid for T in [-35, 0] degrees C.
    temperature_c: float = spec_field(real(-35.0, 0.0, unit="degrees Celsius"), -5.0)
    package_radius_m: float = spec_field(real(0.0, 10.0, lo_open=True, unit="metres"), 0.05)
    snowfall_depth_m: float = spec_field(real(0.0, 100.0, lo_open=True, unit="metres"), 0.25)
    # The shape-function smoothing alpha is defined on (0, 1]; the paper uses 0.8 throughout.
    alpha: float = spec_field(real(0.0, 1.0, lo_open=True), 0.8)
    # The paper's 128 is for packages carrying a whole sphere; thin deposits carry ~1/20 of that,
    # and each renormalizes only where it moved the surface, so a larger buffer costs little.
    propagation_buffer: int = spec_field(integer(1, 1_000_000, unit="propagations"), 4096)
    seed: int = spec_field(integer(0, 2**64 - 1), 1)  # the native generator's 64-bit seed
    # Peak height of one package's deposit on level ground: a thin layer, so that overlapping
    # deposits average to a smooth surface. Below a tenth of a voxel a deposit is lost in the
    # grid's noise (and the package count explodes); above 4 voxels the snow turns lumpy.
    deposit_height_voxels: float = spec_field(real(0.1, 4.0, unit="voxels"), 1.0)
    fall_speed_mps: float = spec_field(real(0.0, 10.0, lo_open=True, unit="m/s"), 1.0)
    # "packages" traces snow packages (the paper's method); "exposure" is the fast preview
    # (native/exposure.h): rays up the snowfall direction, no packages.
    method: str = spec_field(Choice(options=METHODS), "packages")
    # The exposure method's cone of snowfall directions (flutter, turbulence): a half-angle. Past
    # 45 degrees a tilted snowfall's cone reaches below the horizon, and "the snowfall
    # direction" no longer means much.
    spread_deg: float = spec_field(real(0.0, 45.0, unit="degrees"), 10.0)


@dataclass(frozen=True)
class GridSection:
    # One of the two sets the level-set voxel size; both given is an error, neither = 128.
    resolution: int | None = spec_field(integer(8, 4096, unit="voxels across the largest horizontal extent"), 128)
    # A micrometre to a kilometre: outside that the voxel counts overflow before the guard rails
    # can judge them.
    voxel_size_m: float | None = spec_field(real(1e-6, 1000.0, unit="metres"), None)


@dataclass(frozen=True)
class WindSection:
    mode: str = spec_field(Choice(options=("none", "constant", "fluid")), "none")
    velocity_mps: tuple[float, float, float] = spec_field(
        Array(length=3, item=real(), unit="m/s, stage axes"), (0.0, 0.0, 0.0))
    fluid_resolution: int = spec_field(integer(8, 512, unit="cells across the largest extent"), 64)
    # Air at about 15 C is 1.5e-5. An eddy viscosity standing in for turbulence is of the order
    # kappa u* z, about 10 m^2/s for u* = 1 m/s at 25 m; beyond that the explicit diffusion's time
    # step (h^2 / 6 nu) shrinks without bound and the solve never ends.
    viscosity_m2ps: float = spec_field(real(0.0, 10.0, unit="m^2/s"), 1.5e-5)
    advection: str = spec_field(Choice(options=("semi_lagrangian", "bfecc", "maccormack")), "semi_lagrangian")
    # Fedkiw, Stam & Jensen 2001's epsilon (force epsilon h N x omega) is of order one; at 2 the
    # flow past fig12_drift's cube is no longer a cube's (bench/cube_wind.py), and far beyond it
    # the force feeds itself and the solver diverges.
    vorticity_confinement: float = spec_field(real(0.0, 1.0), 0.0)
    # "log": the fluid's inflow is the atmospheric boundary layer's log law (roughness
    # drift.roughness_m), velocity_mps being the wind at reference_height_m; saltation needs it,
    # since a uniform inflow gives the wrong u* near the ground. "uniform" keeps every older shot.
    profile: str = spec_field(Choice(options=("uniform", "log")), "uniform")
    reference_height_m: float = spec_field(real(0.0, 1000.0, lo_open=True, unit="metres"), 10.0)


@dataclass(frozen=True)
class DriftSection:
    """Drifting snow, beyond the paper (native/drift.h): saltation erodes landed snow where the
    friction velocity exceeds its threshold and drops it where the flux converges."""
    mode: str = spec_field(Choice(options=("none", "saltation")), "none")
    # Aerodynamic roughness z0 of a snow surface, 1e-4 to 1e-3 m (Pomeroy & Gray 1990 use 2e-4 m).
    roughness_m: float = spec_field(real(0.0, 0.1, lo_open=True, unit="metres"), 2e-4)
    # Unset: Li & Pomeroy 1997's dry-snow threshold from snow.temperature_c (0.33 m/s at -5 C);
    # fresh snow moves from 0.15-0.20 m/s (Oikawa et al.). Field values reach 0.07-0.7 m/s.
    threshold_friction_velocity_mps: float | None = spec_field(real(0.0, 2.0, lo_open=True, unit="m/s"), None)
    # A_ero of the erosion flux A_ero rho_s u* (1 - u*t^2 / u*^2), as in Tominaga-type models.
    erosion_coefficient: float = spec_field(real(0.0, 0.1, lo_open=True), 7e-4)
    # Of the snow that lies and drifts: fresh snow 50-200 kg/m^3, wind-packed 300-400.
    snow_density_kgm3: float = spec_field(real(20.0, 917.0, unit="kg/m^3"), 150.0)
    # The wind blows through the whole snowfall for this long, split evenly over the frames.
    storm_duration_s: float = spec_field(real(0.0, 1e7, lo_open=True, unit="seconds"), 3600.0)


@dataclass(frozen=True)
class RenderSection:
    resolution: tuple[int, int] = spec_field(
        Array(length=2, item=integer(16, 8192), scalar_ok=True, unit="pixels, width x height"), (512, 512))
    spp: int = spec_field(integer(1, 65536, unit="samples per pixel"), 64)
    turntable_frames: int = spec_field(integer(1, 10000), 48)
    sun_elevation_deg: float = spec_field(real(-90.0, 90.0, unit="degrees"), 45.0)
    sun_azimuth_deg: float = spec_field(real(-360.0, 360.0, unit="degrees"), 135.0)
    sun_irradiance: float = spec_field(real(0.0, lo_open=True, unit="W/m^2, relative"), 3.0)
    sky_radiance: float = spec_field(real(0.0, unit="W/m^2/sr, relative"), 0.4)
    # "" = automatic turntable camera, else an absolute USD prim path such as /World/Cam.
    camera: str = spec_field(Text(pattern=r"(/[A-Za-z_][A-Za-z0-9_]*)*",
                             pattern_text="'' or an absolute prim path like /World/Camera"), "")
    camera_elevation_deg: float = spec_field(real(-89.0, 89.0, unit="degrees"), 25.0)
    variant: str = spec_field(Choice(options=("auto", "cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")), "auto")


@dataclass(frozen=True)
class PublishSection:
    # The published grids' narrow band (the sim's is ceil(r_wp/dx) + 3 voxels, 29 for fig10 at
    # 512): meshing reads one voxel each side of the surface and the normals one more, so 2 is the
    # least; the sim's band caps it.
    band_voxels: int = spec_field(integer(2, 64, unit="voxels each side of the surface"), 3)
    # `surface` (phi_dynamic) is what colliders read: the sign and the distance near the surface,
    # which 2 voxels hold. `snow`, the grid users mesh, filter and offset, keeps OpenVDB's usual 3
    # (a 2-voxel band reads 0.8 % apart after two Gaussian passes). Issue 13's 512-voxel fig10
    # frame is 50.9 MB with both at 3 and 47.2 MB with this at 2, against its target of 50 MB.
    surface_band_voxels: int = spec_field(integer(2, 64, unit="voxels each side of the surface"), 2)
    # 16-bit halves keep about three significant digits: a thousandth of a voxel over a 3-voxel band.
    half_float: bool = spec_field(Bool(), True)
    # OpenVDB volumeToMesh's adaptivity: 0 keeps one vertex per surface voxel. Its merged faces cut
    # curves: up to 0.02 they stay within half a voxel of the level set (spheres of 8 to 64 voxels,
    # tests/test_levelset.py), at 0.05 a 32-voxel sphere's are 0.6 voxel off, at 0.2 an 8-voxel one's 0.9.
    # The default is the most merging that keeps that bound: the lightest mesh that is still as close.
    mesh_adaptivity: float = spec_field(real(0.0, 0.02), 0.02)


SECTIONS: dict[str, type] = {
    "shot": ShotSection, "snow": SnowSection, "grid": GridSection,
    "wind": WindSection, "drift": DriftSection, "render": RenderSection, "publish": PublishSection,
}


def _fields(section: str) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(SECTIONS[section])}


def _known_dotted() -> list[str]:
    return [f"{s}.{k}" for s in SECTIONS for k in _fields(s)]


@dataclass(frozen=True)
class ShotConfig:
    shot: ShotSection
    snow: SnowSection
    grid: GridSection
    wind: WindSection
    drift: DriftSection
    render: RenderSection
    publish: PublishSection
    path: Path  # the shot.toml, absolute

    @property
    def shot_dir(self) -> Path:
        return self.path.parent

    @property
    def scene_path(self) -> Path:
        """The USD scene, absolute; ``shot.scene`` is relative to the shot.toml's folder."""
        return (self.shot_dir / self.shot.scene).resolve()

    def default_out_dir(self) -> Path:
        """``out/<shot name>``, relative to the current directory; ``out/<shot name>-preview`` for
        the exposure method, so that a preview never takes the place of the full simulation."""
        suffix = "-preview" if self.snow.method == "exposure" else ""
        return Path("out") / f"{self.shot.name}{suffix}"

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """TOML-native nested dict of every key (unset grid key omitted)."""
        data: dict[str, dict[str, Any]] = {}
        for section in SECTIONS:
            values = getattr(self, section)
            data[section] = {
                name: f.metadata["spec"].to_plain(getattr(values, name))
                for name, f in _fields(section).items() if getattr(values, name) is not None
            }
        return data

    def to_toml(self) -> str:
        """Canonical shot.toml text (current schema, every key explicit); round-trips via load."""
        lines = [f"# snowpipe shot config, schema {CURRENT_SCHEMA}; keys: docs/shot-toml.md"]
        for section, values in self.to_dict().items():
            lines += ["", f"[{section}]"] + [f"{k} = {toml_scalar(v)}" for k, v in values.items()]
        return "\n".join(lines) + "\n"

    def replace(self, **dotted: Any) -> ShotConfig:
        """A validated copy with ``section.key`` values changed: ``cfg.replace(**{'grid.resolution': 64})``."""
        return self._changed([(key, value, f"replace({key}={value!r})") for key, value in dotted.items()])

    def override(self, key: str, value: Any, source: str) -> ShotConfig:
        """A validated copy with ``key`` (``section.key``) set to ``value`` by a command-line flag;
        an error names ``source`` (say ``--spp 0``) as ``--set`` names its text."""
        return self._changed([(key, value, source)])

    def _changed(self, changes: list[tuple[str, Any, str]]) -> ShotConfig:
        data = self.to_dict()
        sources: dict[str, str] = {}
        for key, value, source in changes:
            _set_dotted(data, sources, key, _plain(value), source)
        return _build(data, sources, self.path)


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


# --------------------------------------------------------------------------------------------
# Schema upgrades
# --------------------------------------------------------------------------------------------

Upgrade = Callable[[dict[str, Any], str], dict[str, Any]]
_UPGRADES: dict[int, Upgrade] = {}


def register_upgrade(from_version: int) -> Callable[[Upgrade], Upgrade]:
    """Register ``fn(raw, source) -> raw`` taking a raw TOML dict from ``from_version`` to +1."""

    def register(fn: Upgrade) -> Upgrade:
        if from_version in _UPGRADES:
            raise ValueError(f"an upgrade from schema {from_version} is already registered")
        _UPGRADES[from_version] = fn
        return fn

    return register


@register_upgrade(0)
def _upgrade_0_to_1(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """Schema 0 named the temperature ``snow.temperature``; schema 1 adds the unit: ``temperature_c``."""
    snow = raw.get("snow")
    if isinstance(snow, dict) and "temperature" in snow:
        if "temperature_c" in snow:
            raise ConfigError(f"{source}: snow.temperature and snow.temperature_c both given in a "
                              f"schema-0 file; keep only snow.temperature (schema 0's name)")
        snow["temperature_c"] = snow.pop("temperature")
    return raw


@register_upgrade(1)
def _upgrade_1_to_2(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """Schema 1 packages carried a sphere of snow of radius ``package_radius_m`` and lost most of it
    to run-off; schema 2 packages carry a thin layer (``snow.deposit_height_voxels``) that stays where
    it lands. No key changes, but the same file now keeps its ``snowfall_depth_m`` on open ground."""
    snow = raw.get("snow")
    depth = snow.get("snowfall_depth_m", 0.25) if isinstance(snow, dict) else 0.25
    log.warning("%s: a schema 1 shot: its snow now stays where it lands, so snow.snowfall_depth_m = %s is "
                "the depth on open ground; lower it if it was raised to make up for run-off, then set "
                "shot.schema = 2", source, _show(depth))
    return raw


#: Keys an upgrade renames, by the schema that had the old name.
_RENAMED_FROM: dict[int, dict[str, str]] = {0: {"snow.temperature_c": "snow.temperature"}}


def _file_version(raw: dict[str, Any]) -> Any:
    shot = raw.get("shot")
    return shot.get("schema", CURRENT_SCHEMA) if isinstance(shot, dict) else CURRENT_SCHEMA


def _renamed_sources(raw: dict[str, Any], source: str) -> dict[str, str]:
    """For each key the upgrades will rename, where the file gave it: an error about the new
    key then names the old one, which is the key the user can find in the file."""
    version = _file_version(raw)
    found: dict[str, str] = {}
    if not is_int(version):
        return found  # _upgrade refuses it
    for step in range(max(version, 0), CURRENT_SCHEMA):
        for new, old in _RENAMED_FROM.get(step, {}).items():
            section, _, key = old.partition(".")
            if isinstance(raw.get(section), dict) and key in raw[section]:
                found[new] = f"{source}, {old} (schema {version}'s name)"
    return found


def _upgrade(raw: dict[str, Any], source: str) -> dict[str, Any]:
    version = _file_version(raw)
    if not is_int(version) or not 0 <= version <= CURRENT_SCHEMA:
        raise ConfigError(f"{source}: shot.schema = {_show(version)}: expected an integer in "
                          f"[0, {CURRENT_SCHEMA}] (this snowpipe reads schemas up to {CURRENT_SCHEMA})")
    for step in range(version, CURRENT_SCHEMA):
        raw = _UPGRADES[step](raw, source)
        log.info("%s: upgraded shot config from schema %d to %d", source, step, step + 1)
    if isinstance(raw.get("shot"), dict):
        raw["shot"]["schema"] = CURRENT_SCHEMA
    return raw


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _show(value: Any) -> str:
    """The offending value on one line, shortened: fuzzed or pasted values can be huge."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _name(text: str) -> str:
    """A section or key name as typed, quoted when TOML needed quotes (it may hold newlines)."""
    return text if re.fullmatch(r"[A-Za-z0-9_-]+", text) else repr(text)


def _suggest(section: str, key: str | None) -> str:
    if key is None:
        match = difflib.get_close_matches(section, list(SECTIONS), n=1)
        return f"; did you mean [{match[0]}]?" if match else f"; sections: {', '.join(SECTIONS)}"
    # The same key in another section is the likelier slip than a near-miss spelling here:
    # [grid] fluid_resolution means wind.fluid_resolution, not grid.resolution.
    exact = [f"{other}.{key}" for other in SECTIONS if other != section and key in _fields(other)]
    if exact:
        return f"; did you mean {exact[0]}?"
    match = difflib.get_close_matches(key, list(_fields(section)), n=1)
    if match:
        return f"; did you mean {section}.{match[0]}?"
    match = difflib.get_close_matches(f"{section}.{key}", _known_dotted(), n=1)
    if match:
        return f"; did you mean {match[0]}?"
    return f"; keys in [{section}]: {', '.join(_fields(section))}"


def _section_values(section: str, table: dict[str, Any], sources: dict[str, str], default_source: str) -> Any:
    fields = _fields(section)
    for key, value in table.items():
        if key not in fields:
            src = sources.get(f"{section}.{key}", default_source)
            raise ConfigError(f"{src}: unknown key {section}.{_name(key)} = {_show(value)}"
                              f"{_suggest(section, key)}")
    if section == "grid":
        _check_grid_choice(table, sources, default_source)
    values: dict[str, Any] = {}
    for name, f in fields.items():
        dotted = f"{section}.{name}"
        if name not in table:
            if f.default is REQUIRED:
                raise ConfigError(f"{default_source}: missing required key {dotted} "
                                  f"(expected {f.metadata['spec'].allowed()})")
            values[name] = f.default
            continue
        try:
            values[name] = f.metadata["spec"].coerce(table[name])
        except Invalid as bad:
            src = sources.get(dotted, default_source)
            raise ConfigError(f"{src}: {dotted} = {_show(table[name])}: expected {bad}") from None
    if section == "grid" and "voxel_size_m" in table:
        values["resolution"] = None  # the voxel size was given instead
    return SECTIONS[section](**values)


def _check_grid_choice(table: dict[str, Any], sources: dict[str, str], default_source: str) -> None:
    if "resolution" in table and "voxel_size_m" in table:
        src = sources.get("grid.voxel_size_m", default_source)
        raise ConfigError(f"{src}: grid.resolution = {_show(table['resolution'])} and grid.voxel_size_m = "
                          f"{_show(table['voxel_size_m'])} both given; expected one of them, not both")


def _build(raw: dict[str, Any], sources: dict[str, str], path: Path) -> ShotConfig:
    """Validate an upgraded raw dict into a ShotConfig.

    ``sources`` maps the dotted keys set by overrides to their ``--set`` text, so an error
    names what the user typed; every other key is blamed on the file.
    """
    file_src = str(path)
    for section, table in raw.items():
        if section not in SECTIONS and not isinstance(table, dict):
            # A key written before any [section] header.
            home = [f"{s}.{section} (under [{s}])" for s in SECTIONS if section in _fields(s)]
            hint = f"; did you mean {home[0]}?" if home else f"; keys go under a section: {', '.join(SECTIONS)}"
            raise ConfigError(f"{file_src}: key {_name(section)} = {_show(table)} outside any [section]{hint}")
        if section not in SECTIONS:
            raise ConfigError(f"{file_src}: unknown section [{_name(section)}]{_suggest(section, None)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{file_src}: {section} = {_show(table)}: expected a table [{section}]")
    if "shot" not in raw:
        raise ConfigError(f"{file_src}: missing required section [shot] (with name and scene)")
    sections = {s: _section_values(s, raw.get(s, {}), sources, file_src) for s in SECTIONS}
    _check_method_wind(sections["snow"], sections["wind"], sources, file_src)
    _check_drift(sections["snow"], sections["wind"], sections["drift"], sources, file_src)
    return ShotConfig(path=path, **sections)


def _check_method_wind(snow: SnowSection, wind: WindSection, sources: dict[str, str], default_source: str) -> None:
    """The exposure method tilts its snowfall by one constant wind; it cannot follow a fluid's
    field around the scene, so that pair is refused rather than silently simplified."""
    if snow.method == "exposure" and wind.mode == "fluid":
        src = sources.get("snow.method", sources.get("wind.mode", default_source))
        wind_src = sources.get("wind.mode", default_source)
        wind_from = f" (given in {wind_src})" if wind_src != src else ""
        raise ConfigError(f"{src}: snow.method = 'exposure' with wind.mode = 'fluid'{wind_from}: the exposure preview "
                          f"tilts the snowfall by a constant wind only; use wind.mode = 'constant' (with "
                          f"wind.velocity_mps) for the preview, or snow.method = 'packages'")


def _check_drift(snow: SnowSection, wind: WindSection, drift: DriftSection, sources: dict[str, str],
                 default_source: str) -> None:
    """Pairs that cannot work: a log inflow belongs to the fluid (a constant wind has no ground to
    shape it), and saltation works on landed packages, which the exposure preview has none of."""
    if wind.profile == "log" and wind.mode != "fluid":
        src = sources.get("wind.profile", sources.get("wind.mode", default_source))
        raise ConfigError(f"{src}: wind.profile = 'log' with wind.mode = {wind.mode!r}: the log profile is the "
                          f"fluid's inflow; use wind.mode = 'fluid' or wind.profile = 'uniform'")
    if (wind.profile == "log" or drift.mode == "saltation") and wind.reference_height_m <= drift.roughness_m:
        src = sources.get("wind.reference_height_m", sources.get("drift.roughness_m", default_source))
        raise ConfigError(f"{src}: wind.reference_height_m = {wind.reference_height_m:g} is not above "
                          f"drift.roughness_m = {drift.roughness_m:g}: the log law's wind is zero at the roughness "
                          f"height and meaningless under it; give the wind's height above the snow, e.g. 10")
    if drift.mode == "saltation" and snow.method != "packages":
        src = sources.get("drift.mode", sources.get("snow.method", default_source))
        raise ConfigError(f"{src}: drift.mode = 'saltation' with snow.method = {snow.method!r}: drifting snow "
                          f"moves the packages' landed snow; use snow.method = 'packages' or drift.mode = 'none'")


def ignored_settings(cfg: ShotConfig) -> list[str]:
    """Wind settings that nothing reads with this shot's modes, one line each naming the keys:
    a velocity under ``wind.mode = "none"``, or drifting snow in calm air, is almost always a
    mistake (a shot that sets them does so for an effect). Keys that only one ``snow.method``
    reads are not listed: one shot serves both its preview and its full run."""
    lines = []
    if cfg.wind.mode == "none" and any(cfg.wind.velocity_mps):
        lines.append(f"{cfg.path}: wind.velocity_mps = {_show(_plain(cfg.wind.velocity_mps))} does nothing with "
                     f"wind.mode = 'none' (the snow falls straight down); set wind.mode = 'constant' or 'fluid'")
    if cfg.drift.mode == "saltation" and (cfg.wind.mode == "none" or not any(cfg.wind.velocity_mps)):
        lines.append(f"{cfg.path}: drift.mode = 'saltation' in calm air does nothing: drifting snow needs "
                     f"wind.mode = 'constant' or 'fluid' with a wind.velocity_mps")
    return lines


# --------------------------------------------------------------------------------------------
# Loading and overrides
# --------------------------------------------------------------------------------------------


def _set_dotted(raw: dict[str, Any], sources: dict[str, str], dotted: str, value: Any, source: str) -> None:
    section, _, key = dotted.partition(".")
    if not section or not key or "." in key:
        raise ConfigError(f"{source}: key {dotted!r} must look like section.key, e.g. snow.temperature_c")
    if dotted == "shot.schema":
        raise ConfigError(f"{source}: shot.schema cannot be overridden (it names the file's layout)")
    if section not in SECTIONS:
        raise ConfigError(f"{source}: unknown section [{_name(section)}]{_suggest(section, None)}")
    table = raw.setdefault(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{section}] in the file is not a table")
    # Setting one grid key replaces the file's choice of the other: --set grid.resolution=32
    # on a shot that gives voxel_size_m means "use resolution 32". Two overrides still clash.
    other = {"grid.resolution": "voxel_size_m", "grid.voxel_size_m": "resolution"}.get(dotted)
    if other and f"grid.{other}" not in sources:
        table.pop(other, None)
    table[key] = value
    sources[dotted] = source


def parse_override(text: str) -> tuple[str, Any]:
    """``'snow.temperature_c=-8'`` -> ``('snow.temperature_c', -8)``; the value is parsed as TOML.

    A value that is not valid TOML is taken as a bare string, so ``wind.mode=constant`` works.
    """
    source = f"--set {text!r}"
    key, eq, value_text = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise ConfigError(f"{source}: expected section.key=value, e.g. snow.temperature_c=-8")
    if "\n" in value_text or "\r" in value_text:
        raise ConfigError(f"{source}: the value must be on one line")
    try:
        value = tomllib.loads(f"v = {value_text}")["v"]
    except tomllib.TOMLDecodeError:
        value = value_text.strip()
    return key, value


def _takes_text(dotted: str) -> bool:
    section, _, key = dotted.partition(".")
    field = _fields(section).get(key) if section in SECTIONS else None
    return field is not None and isinstance(field.metadata["spec"], (Text, Choice))


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_bytes().decode("utf-8-sig")  # Windows editors start UTF-8 with a BOM
    except FileNotFoundError:
        raise ConfigError(f"{path}: shot config not found") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read shot config ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        where = re.search(r"\(at line (\d+), column (\d+)\)", message)
        if where:
            message = message[: where.start()].strip()
            raise ConfigError(f"{path}:{where.group(1)}:{where.group(2)}: TOML syntax error: {message}") from None
        raise ConfigError(f"{path}: TOML syntax error: {message}") from None


_USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


def shot_file(path: Path | str) -> Path:
    """The absolute shot.toml for a shot folder or a shot.toml path."""
    path = Path(path)
    if path.is_dir() and path.name != SHOT_FILE:  # a folder named shot.toml is a mistake to name
        path = path / SHOT_FILE
    return path.absolute()


def load_shot(path: Path | str, overrides: Sequence[str] = ()) -> ShotConfig:
    """Load, upgrade and validate a shot; ``overrides`` are ``--set section.key=value`` texts.

    ``path`` is the shot folder or its shot.toml. Raises ConfigError (one line) on any problem.
    """
    if isinstance(overrides, str):  # a lone "a.b=c" would otherwise be read letter by letter
        raise TypeError("overrides must be a sequence of 'section.key=value' strings, not one string")
    toml_path = shot_file(path)
    if toml_path.suffix.lower() in _USD_SUFFIXES:
        raise ConfigError(f"{toml_path}: a USD scene, not a shot; give the shot folder or its {SHOT_FILE}, whose "
                          f"[shot] scene names this file")
    if toml_path.is_dir():
        raise ConfigError(f"{toml_path}: a folder, not a shot config file (give a shot folder or its {SHOT_FILE})")
    if not toml_path.is_file():
        raise ConfigError(f"{toml_path}: shot config not found (give a shot folder or its {SHOT_FILE})")
    # An upgrade's advice waits for the file to load: a refused file gets only its error line.
    with held_warnings(__name__) as advice:
        raw = _read_toml(toml_path)
        # dotted key -> what gave it, when not the file's own key: a --set text, an old name
        sources = _renamed_sources(raw, str(toml_path))
        raw = _upgrade(raw, str(toml_path))
        # The file's own clash first: an override of one grid key drops the file's other one.
        if isinstance(raw.get("grid"), dict):
            _check_grid_choice(raw["grid"], {}, str(toml_path))
        for text in overrides:
            key, value = parse_override(text)
            if not isinstance(value, str) and _takes_text(key):
                value = text.partition("=")[2].strip()  # shot.name=101 names a shot "101", not a number
            _set_dotted(raw, sources, key, value, f"--set {text!r}")
        cfg = _build(raw, sources, toml_path)
    advice.emit_held()
    return cfg


def hashed_settings(cfg: ShotConfig) -> dict[str, Any]:
    """The settings that change the simulation or its published files, as plain values: the
    shot's frame range and fps and the snow, grid, wind and publish sections. Render settings and
    the shot's name are left out, so re-rendering keeps a checkpoint; a changed [publish] is
    refused like a changed simulation, so no output mixes frames published two ways."""
    plain = cfg.to_dict()
    return {
        "shot": {"frames": list(cfg.shot.frames), "fps": cfg.shot.fps},
        "snow": plain["snow"],
        "grid": {"resolution": cfg.grid.resolution, "voxel_size_m": cfg.grid.voxel_size_m},
        "wind": plain["wind"],
        "drift": plain["drift"],
        "publish": plain["publish"],
    }


def config_hash(cfg: ShotConfig, extra: bytes = b"") -> str:
    """sha256 hex over hashed_settings, less the last frame, plus ``extra`` (the scene bytes).

    The last frame is left out here; the checkpoint key adds it, since the snowfall per frame
    depends on the frame count.
    """
    settings = hashed_settings(cfg)
    shot = settings.pop("shot")
    payload = {"hash_format": _HASH_FORMAT, "schema": CURRENT_SCHEMA, "first_frame": shot["frames"][0],
               "fps": shot["fps"], **settings}
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode())
    digest.update(b"\0")
    digest.update(extra)
    return digest.hexdigest()
