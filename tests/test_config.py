"""Tests for snowpipe.config: schema, validation, overrides, upgrades, round trip, hashing."""
from __future__ import annotations

import dataclasses
import logging
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from snowpipe import config
from snowpipe.config import (
    CURRENT_SCHEMA,
    SECTIONS,
    GridSection,
    config_hash,
    load_shot,
    parse_override,
    register_upgrade,
)
from snowpipe.exceptions import ConfigError

REPO = Path(__file__).resolve().parents[1]
MINIMAL = '[shot]\nname = "demo"\nscene = "scene.usda"\n'


def write_shot(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "shot.toml"
    path.write_text(text)
    return path


def shot_with(folder: Path, section: str, key: str, value_text: str) -> Path:
    """A minimal valid shot with one extra ``section.key = value_text`` line."""
    if section == "shot":
        lines = {"name": '"demo"', "scene": '"scene.usda"', key: value_text}
        return write_shot(folder, "[shot]\n" + "".join(f"{k} = {v}\n" for k, v in lines.items()))
    return write_shot(folder, f"{MINIMAL}\n[{section}]\n{key} = {value_text}\n")


def toml_value(text: str) -> Any:
    return tomllib.loads(f"v = {text}")["v"]


def test01_minimal_file_gets_every_default(tmp_path: Path) -> None:
    cfg = load_shot(write_shot(tmp_path, MINIMAL))
    for name, cls in SECTIONS.items():
        if name != "shot":
            assert getattr(cfg, name) == cls(), name
    assert cfg.shot.frames == (1, 24) and cfg.shot.fps == 24.0 and cfg.shot.schema == CURRENT_SCHEMA
    assert cfg.grid == GridSection(resolution=128, voxel_size_m=None)
    assert cfg.render.resolution == (512, 512)


def test02_folder_or_file_and_derived_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_shot(tmp_path / "shots" / "demo", MINIMAL.replace("scene.usda", "../assets/s.usda"))
    monkeypatch.chdir(tmp_path)
    by_folder, by_file = load_shot("shots/demo"), load_shot("shots/demo/shot.toml")
    assert by_folder == by_file
    assert by_folder.path == path and by_folder.path.is_absolute()
    assert by_folder.shot_dir == path.parent
    assert by_folder.scene_path == (tmp_path / "shots" / "assets" / "s.usda").resolve()
    assert by_folder.default_out_dir() == Path("out") / "demo"


# Every validation rule: (section, key, TOML value text) that must be refused.
INVALID = [
    ("shot", "name", '""'), ("shot", "name", '"a b"'), ("shot", "name", '"x/y"'), ("shot", "name", "5"),
    ("shot", "scene", '""'), ("shot", "scene", "3"),
    ("shot", "frames", "[5, 1]"), ("shot", "frames", "[1]"), ("shot", "frames", "[1, 2, 3]"),
    ("shot", "frames", "[1.0, 2]"), ("shot", "frames", "[-1, 3]"), ("shot", "frames", '"1-24"'),
    ("shot", "frames", "[true, 2]"),
    ("shot", "fps", "0"), ("shot", "fps", "-1.0"), ("shot", "fps", '"24"'), ("shot", "fps", "nan"),
    ("shot", "fps", "inf"), ("shot", "fps", "0.5"), ("shot", "fps", "1001"),
    ("shot", "name", '"' + "a" * 65 + '"'),
    ("snow", "temperature_c", "0.5"), ("snow", "temperature_c", "-35.1"), ("snow", "temperature_c", '"cold"'),
    ("snow", "temperature_c", "true"),
    ("snow", "package_radius_m", "0"), ("snow", "package_radius_m", "10.5"),
    ("snow", "snowfall_depth_m", "0.0"), ("snow", "snowfall_depth_m", "100.1"),
    ("snow", "alpha", "0"), ("snow", "alpha", "1.01"), ("snow", "alpha", "false"),
    ("snow", "propagation_buffer", "0"), ("snow", "propagation_buffer", "1000001"),
    ("snow", "propagation_buffer", "128.0"),
    ("snow", "seed", "-1"), ("snow", "seed", "1.5"), ("snow", "seed", "true"),
    ("snow", "fall_speed_mps", "0"), ("snow", "fall_speed_mps", "10.01"),
    ("grid", "resolution", "7"), ("grid", "resolution", "4097"), ("grid", "resolution", "64.0"),
    ("grid", "voxel_size_m", "0"), ("grid", "voxel_size_m", "-0.1"), ("grid", "voxel_size_m", '"0.1"'),
    ("wind", "mode", '"gale"'), ("wind", "mode", "1"), ("wind", "mode", '"Constant"'),
    ("wind", "velocity_mps", "[1, 0]"), ("wind", "velocity_mps", '[1, 0, "a"]'),
    ("wind", "velocity_mps", "[1, 0, nan]"), ("wind", "velocity_mps", "1"),
    ("wind", "fluid_resolution", "7"), ("wind", "fluid_resolution", "513"),
    ("wind", "viscosity_m2ps", "-1e-6"), ("wind", "viscosity_m2ps", "10.5"),
    ("wind", "advection", '"rk4"'),
    ("wind", "vorticity_confinement", "-0.1"), ("wind", "vorticity_confinement", "1.01"),
    ("wind", "vorticity_confinement", "1e300"),
    ("render", "resolution", "15"), ("render", "resolution", "8193"), ("render", "resolution", "[512]"),
    ("render", "resolution", "[512, 8193]"), ("render", "resolution", "[512.0, 512]"),
    ("render", "resolution", "512.0"),
    ("render", "spp", "0"), ("render", "spp", "65537"),
    ("render", "turntable_frames", "0"), ("render", "turntable_frames", "10001"),
    ("render", "sun_elevation_deg", "91"), ("render", "sun_elevation_deg", "-90.5"),
    ("render", "sun_azimuth_deg", "361"), ("render", "sun_azimuth_deg", "-360.5"),
    ("render", "sun_irradiance", "0"),
    ("render", "sky_radiance", "-0.1"),
    ("render", "camera", '"World/Cam"'), ("render", "camera", '"/World/Cam/"'), ("render", "camera", "1"),
    ("render", "camera_elevation_deg", "90"), ("render", "camera_elevation_deg", "-89.5"),
    ("render", "variant", '"cuda"'),
    ("publish", "band_voxels", "1"), ("publish", "band_voxels", "65"), ("publish", "band_voxels", "3.0"),
    ("publish", "surface_band_voxels", "1"), ("publish", "surface_band_voxels", "65"),
    ("publish", "half_float", "1"), ("publish", "half_float", '"yes"'),
    ("publish", "mesh_adaptivity", "-0.1"), ("publish", "mesh_adaptivity", "0.021"),
    ("publish", "mesh_adaptivity", "true"),
]


@pytest.mark.parametrize(("section", "key", "value_text"), INVALID)
def test03_invalid_value_is_one_line_naming_file_key_value(
        tmp_path: Path, section: str, key: str, value_text: str) -> None:
    path = shot_with(tmp_path, section, key, value_text)
    with pytest.raises(ConfigError) as err:
        load_shot(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    assert f"{section}.{key} = {toml_value(value_text)!r}: expected " in message


# Boundary values that must be accepted, with the value the config must hold.
VALID = [
    ("shot", "frames", "[0, 0]", (0, 0)), ("shot", "fps", "30", 30.0),
    ("snow", "temperature_c", "-35", -35.0), ("snow", "temperature_c", "0", 0.0),
    ("snow", "package_radius_m", "10", 10.0), ("snow", "snowfall_depth_m", "100", 100.0),
    ("snow", "alpha", "1", 1.0), ("snow", "propagation_buffer", "1", 1),
    ("snow", "propagation_buffer", "1000000", 1000000), ("snow", "seed", "0", 0),
    ("snow", "fall_speed_mps", "10", 10.0),
    ("grid", "resolution", "8", 8), ("grid", "resolution", "4096", 4096),
    ("wind", "velocity_mps", "[1, -2.5, 0]", (1.0, -2.5, 0.0)), ("wind", "fluid_resolution", "8", 8),
    ("wind", "fluid_resolution", "512", 512), ("wind", "viscosity_m2ps", "0", 0.0),
    ("wind", "advection", '"maccormack"', "maccormack"),
    ("render", "resolution", "16", (16, 16)), ("render", "resolution", "[8192, 16]", (8192, 16)),
    ("render", "spp", "65536", 65536), ("render", "sun_elevation_deg", "-90", -90.0),
    ("render", "sun_azimuth_deg", "360", 360.0), ("render", "sky_radiance", "0", 0.0),
    ("render", "camera", '"/World/Cam_1"', "/World/Cam_1"), ("render", "camera_elevation_deg", "89", 89.0),
    ("render", "variant", '"scalar_rgb"', "scalar_rgb"),
    ("publish", "band_voxels", "2", 2), ("publish", "band_voxels", "64", 64),
    ("publish", "surface_band_voxels", "3", 3), ("publish", "surface_band_voxels", "64", 64),
    ("publish", "half_float", "true", True), ("publish", "mesh_adaptivity", "0.02", 0.02),
]


@pytest.mark.parametrize(("section", "key", "value_text", "expected"), VALID)
def test04_boundary_values_accepted_and_coerced(
        tmp_path: Path, section: str, key: str, value_text: str, expected: Any) -> None:
    value = getattr(getattr(load_shot(shot_with(tmp_path, section, key, value_text)), section), key)
    assert value == expected and type(value) is type(expected)


@pytest.mark.parametrize(("text", "suggestion"), [
    ("[snow]\ntemprature_c = -5\n", "did you mean snow.temperature_c?"),
    ("[grid]\nvoxel_size = 0.1\n", "did you mean grid.voxel_size_m?"),
    ("[wind]\nvelocity = [1, 0, 0]\n", "did you mean wind.velocity_mps?"),
    ("[snw]\nalpha = 0.5\n", "did you mean [snow]?"),
    ("[zzzz]\nq = 1\n", "sections: shot, snow, grid, wind, drift, render, publish"),
])
def test05_unknown_key_or_section_suggests_the_closest(tmp_path: Path, text: str, suggestion: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(suggestion)):
        load_shot(write_shot(tmp_path, MINIMAL + text))


def test06_grid_takes_one_of_resolution_or_voxel_size(tmp_path: Path) -> None:
    both = write_shot(tmp_path / "a", MINIMAL + "[grid]\nresolution = 64\nvoxel_size_m = 0.1\n")
    with pytest.raises(ConfigError, match=r"grid\.resolution = 64 and grid\.voxel_size_m = 0\.1 both given"):
        load_shot(both)
    voxel = load_shot(write_shot(tmp_path / "b", MINIMAL + "[grid]\nvoxel_size_m = 0.1\n"))
    assert voxel.grid == GridSection(resolution=None, voxel_size_m=0.1)


@pytest.mark.parametrize(("text", "fragment"), [
    ('[shot]\nscene = "s.usda"\n', "missing required key shot.name"),
    ('[shot]\nname = "x"\n', "missing required key shot.scene"),
    ("[snow]\nalpha = 0.5\n", "missing required section [shot]"),
    (MINIMAL + "snow = 3\n", "unknown key shot.snow"),
    ('snow = 3\n' + MINIMAL, "snow = 3: expected a table [snow]"),
])
def test07_structure_errors(tmp_path: Path, text: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        load_shot(write_shot(tmp_path, text))


def test08_missing_file_and_syntax_error_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=re.escape(str(tmp_path / "nope" / "shot.toml"))):
        load_shot(tmp_path / "nope" / "shot.toml")
    with pytest.raises(ConfigError, match="not found"):
        load_shot(tmp_path)  # a folder with no shot.toml
    broken = write_shot(tmp_path / "b", MINIMAL + "[snow]\nalpha = = 1\n")
    with pytest.raises(ConfigError, match=re.escape(f"{broken}:5:")):
        load_shot(broken)


@pytest.mark.parametrize(("text", "key", "value"), [
    ("snow.temperature_c=-8", "snow.temperature_c", -8),
    ("snow.temperature_c=-8.5", "snow.temperature_c", -8.5),
    ("wind.velocity_mps=[1,0,0]", "wind.velocity_mps", [1, 0, 0]),
    ("wind.mode=constant", "wind.mode", "constant"),
    ('wind.mode="fluid"', "wind.mode", "fluid"),
    ("render.camera=/World/Cam", "render.camera", "/World/Cam"),
    ("render.camera=", "render.camera", ""),
    ("grid.resolution = 32", "grid.resolution", 32),
    ("snow.seed=true", "snow.seed", True),
])
def test09_override_values_parse_as_toml_else_string(text: str, key: str, value: Any) -> None:
    assert parse_override(text) == (key, value)


def test10_overrides_apply_and_errors_name_the_set_text(tmp_path: Path) -> None:
    path = write_shot(tmp_path, MINIMAL + "[grid]\nvoxel_size_m = 0.02\n")
    cfg = load_shot(path, ["snow.temperature_c=-8", "wind.mode=constant", "wind.velocity_mps=[1,0,0]",
                           "render.resolution=[640,480]"])
    assert cfg.snow.temperature_c == -8.0 and cfg.wind.mode == "constant"
    assert cfg.wind.velocity_mps == (1.0, 0.0, 0.0) and cfg.render.resolution == (640, 480)
    # An override of one grid key replaces the file's choice of the other ...
    assert load_shot(path, ["grid.resolution=32"]).grid == GridSection(resolution=32, voxel_size_m=None)
    # ... but two overrides still clash ...
    with pytest.raises(ConfigError, match="both given"):
        load_shot(path, ["grid.resolution=32", "grid.voxel_size_m=0.1"])
    # ... and an override does not hide a file that gives both: it would fail without the --set.
    both = write_shot(tmp_path / "both", MINIMAL + "[grid]\nresolution = 64\nvoxel_size_m = 0.1\n")
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(both))}: grid\.resolution = 64 and "
                                          r"grid\.voxel_size_m = 0\.1 both given"):
        load_shot(both, ["grid.resolution=32"])
    for bad, fragment in [
        ("snow.temperature_c=5", "--set 'snow.temperature_c=5': snow.temperature_c = 5: expected"),
        ("snow.temprature_c=-5", "--set 'snow.temprature_c=-5': unknown key snow.temprature_c"),
        ("temperature=-5", "--set 'temperature=-5': key 'temperature' must look like section.key"),
        ("snow.temperature_c", "--set 'snow.temperature_c': expected section.key=value"),
        ("shot.schema=0", "shot.schema cannot be overridden"),
        ("wind.mode=gale", "--set 'wind.mode=gale': wind.mode = 'gale': expected one of"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(fragment)):
            load_shot(path, [bad])


def test11_round_trip_load_save_load(tmp_path: Path) -> None:
    path = write_shot(tmp_path, MINIMAL + "frames = [3, 9]\nfps = 25\n[snow]\ntemperature_c = -12\n"
                      "[grid]\nvoxel_size_m = 0.015\n[wind]\nmode = \"fluid\"\nviscosity_m2ps = 1e-7\n"
                      "velocity_mps = [0.1, 0.2, 0.3]\n[render]\nresolution = 300\ncamera = \"/Cam\"\n")
    first = load_shot(path)
    saved = write_shot(tmp_path / "copy", first.to_toml())
    second = load_shot(saved)
    assert dataclasses.replace(second, path=first.path) == first
    assert load_shot(write_shot(tmp_path / "again", second.to_toml())).to_toml() == first.to_toml()


def test12_replace_validates_and_keeps_the_rest(tmp_path: Path) -> None:
    cfg = load_shot(write_shot(tmp_path, MINIMAL + "[grid]\nvoxel_size_m = 0.02\n"))
    smaller = cfg.replace(**{"grid.resolution": 64, "render.resolution": (32, 16)})
    assert smaller.grid == GridSection(resolution=64, voxel_size_m=None)
    assert smaller.render.resolution == (32, 16) and smaller.snow == cfg.snow and smaller.path == cfg.path
    with pytest.raises(ConfigError, match=r"snow\.alpha = 2: expected"):
        cfg.replace(**{"snow.alpha": 2})


def test13_schema0_file_is_upgraded(tmp_path: Path) -> None:
    old = load_shot(write_shot(tmp_path / "old", MINIMAL + "schema = 0\n[snow]\ntemperature = -9\n"))
    new = load_shot(write_shot(tmp_path / "new", MINIMAL + "[snow]\ntemperature_c = -9\n"))
    assert old.snow.temperature_c == -9.0 and old.shot.schema == CURRENT_SCHEMA
    assert dataclasses.replace(old, path=new.path) == new
    assert f"schema = {CURRENT_SCHEMA}" in old.to_toml() and "temperature_c = -9.0" in old.to_toml()
    with pytest.raises(ConfigError, match="both given in a schema-0 file"):
        load_shot(write_shot(tmp_path / "both", MINIMAL + "schema = 0\n[snow]\ntemperature = -9\n"
                             "temperature_c = -9\n"))
    # In the current schema the old name is just an unknown key, with a hint.
    with pytest.raises(ConfigError, match="did you mean snow.temperature_c"):
        load_shot(write_shot(tmp_path / "cur", MINIMAL + "[snow]\ntemperature = -9\n"))


@pytest.mark.parametrize("value_text", ["3", "-1", '"1"', "true", "1.0"])
def test14_unknown_schema_version_is_refused(tmp_path: Path, value_text: str) -> None:
    with pytest.raises(ConfigError, match=r"shot\.schema = .*expected an integer in \[0, 2\]"):
        load_shot(write_shot(tmp_path, MINIMAL + f"schema = {value_text}\n"))


def test14b_schema1_file_upgrades_with_a_warning_about_its_snowfall(tmp_path: Path, caplog) -> None:
    """Schema 1 packages lost most of their snow to run-off, so old shots asked for more snowfall
    than they meant; schema 2 keeps it. The upgrade changes no key and says so."""
    with caplog.at_level(logging.WARNING, logger="snowpipe.config"):
        old = load_shot(write_shot(tmp_path / "old", MINIMAL + "schema = 1\n[snow]\nsnowfall_depth_m = 2.0\n"))
    new = load_shot(write_shot(tmp_path / "new", MINIMAL + "[snow]\nsnowfall_depth_m = 2.0\n"))
    assert dataclasses.replace(old, path=new.path) == new
    assert old.snow.deposit_height_voxels == 1.0
    assert any("schema 1" in r.message and "snow.snowfall_depth_m = 2.0" in r.message for r in caplog.records)


def test14c_a_refused_old_file_gets_only_its_error(tmp_path: Path, caplog) -> None:
    """Bad input gets one line: an old file that is then refused gets its error, not the upgrade's
    advice about a config that cannot load anyway; the advice comes once the file loads."""
    bad = write_shot(tmp_path / "bad", MINIMAL + "schema = 0\n[snow]\ntemperature = 5\n")
    with caplog.at_level(logging.INFO, logger="snowpipe.config"):
        # ... blamed on the key the file holds, schema 0's snow.temperature
        with pytest.raises(ConfigError, match=r"shot\.toml, snow\.temperature \(schema 0's name\): "
                                              r"snow\.temperature_c = 5: expected"):
            load_shot(bad)
    assert caplog.records == []
    with caplog.at_level(logging.INFO, logger="snowpipe.config"):
        load_shot(write_shot(tmp_path / "good", MINIMAL + "schema = 0\n[snow]\ntemperature = -5\n"))
    assert [r.levelno for r in caplog.records].count(logging.WARNING) == 1


def test15_upgrade_registry_refuses_a_second_function_for_a_version() -> None:
    with pytest.raises(ValueError, match="already registered"):
        register_upgrade(0)(lambda raw, source: raw)
    # Every version below the current one has an upgrade step.
    assert sorted(config._UPGRADES) == list(range(CURRENT_SCHEMA))


def test16_config_hash_covers_only_simulation_settings(tmp_path: Path) -> None:
    cfg = load_shot(write_shot(tmp_path, MINIMAL))
    base = config_hash(cfg, b"scene")
    assert re.fullmatch(r"[0-9a-f]{64}", base) and config_hash(cfg, b"scene") == base
    for changed in [{"snow.seed": 2}, {"wind.mode": "constant"}, {"grid.resolution": 64},
                    {"grid.voxel_size_m": 0.1}, {"shot.frames": (2, 24)}, {"shot.fps": 30.0},
                    {"wind.viscosity_m2ps": 0.0}, {"publish.band_voxels": 4}, {"publish.half_float": False},
                    {"publish.mesh_adaptivity": 0.0}]:
        assert config_hash(cfg.replace(**changed), b"scene") != base, changed
    assert config_hash(cfg, b"other scene") != base
    for unchanged in [{"render.spp": 8}, {"render.camera": "/Cam"}, {"shot.frames": (1, 99)},
                      {"shot.name": "renamed"}]:
        assert config_hash(cfg.replace(**unchanged), b"scene") == base, unchanged


def test17_every_key_is_documented() -> None:
    doc = (REPO / "docs" / "shot-toml.md").read_text()
    for section, cls in SECTIONS.items():
        assert f"[{section}]" in doc
        for field in dataclasses.fields(cls):
            assert f"`{section}.{field.name}`" in doc, f"{section}.{field.name} missing from docs"


# ---- fuzzing: load_shot returns a config or raises ConfigError, never anything else ----------

KNOWN_KEYS = [f.name for cls in SECTIONS.values() for f in dataclasses.fields(cls)]
_names = st.sampled_from(KNOWN_KEYS + list(SECTIONS) + ["temperature"]) | st.text(min_size=1, max_size=10)
_scalars = (st.booleans() | st.integers(min_value=-(2**63), max_value=2**63 - 1)
            | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
            | st.sampled_from(["none", "constant", "fluid", "bfecc", "/Cam", "", "auto"]))
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=4)
                       | st.dictionaries(_names, inner, max_size=3), max_leaves=8)


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + "}"


def _document(doc: dict[str, Any]) -> str:
    top = [f"{json.dumps(k)} = {_toml(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    tables = [f"[{json.dumps(k)}]\n" + "\n".join(f"{json.dumps(kk)} = {_toml(vv)}" for kk, vv in v.items())
              for k, v in doc.items() if isinstance(v, dict)]
    return "\n".join(top) + "\n" + "\n".join(tables) + "\n"


_documents = st.dictionaries(
    st.sampled_from(list(SECTIONS)) | _names,
    st.dictionaries(_names, _values, max_size=6) | _values, max_size=6)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=_documents, keep_base=st.booleans())
def test18_fuzz_documents_load_or_raise_config_error(tmp_path: Path, doc: dict[str, Any], keep_base: bool) -> None:
    if keep_base:  # start from a valid shot so the fuzz reaches deeper rules than "no [shot]"
        shot = doc.get("shot") if isinstance(doc.get("shot"), dict) else {}
        doc["shot"] = {"name": "fuzz", "scene": "s.usda", **shot}
    path = write_shot(tmp_path, _document(doc))
    try:
        cfg = load_shot(path)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    # Whatever loads keeps the schema's invariants (first <= last, one of the two grid keys, the
    # temperature range of paper 4.1) and round-trips.
    first, last = cfg.shot.frames
    assert 0 <= first <= last
    assert (cfg.grid.resolution is None) != (cfg.grid.voxel_size_m is None)
    assert -35.0 <= cfg.snow.temperature_c <= 0.0
    assert load_shot(write_shot(tmp_path / "rt", cfg.to_toml())).to_toml() == cfg.to_toml()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=40) | st.builds(lambda k, v: f"{k}={v}", st.sampled_from(
    [f"{s}.{f.name}" for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)]), st.text(max_size=12)))
def test19_fuzz_overrides_load_or_raise_config_error(tmp_path: Path, text: str) -> None:
    path = write_shot(tmp_path, MINIMAL)
    try:
        cfg = load_shot(path, [text])
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    # An accepted override changes its own key and nothing else (the grid's two keys go together).
    base, got = load_shot(path).to_dict(), cfg.to_dict()
    changed = {(s, k) for s in base for k in set(base[s]) | set(got[s]) if base[s].get(k) != got[s].get(k)}
    section, key = text.split("=", 1)[0].strip().split(".", 1)
    allowed = {(section, key)} | ({("grid", "resolution"), ("grid", "voxel_size_m")} if section == "grid" else set())
    assert changed <= allowed, (text, changed)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(blob=st.binary(max_size=200))
def test20_fuzz_raw_bytes_load_or_raise_config_error(tmp_path: Path, blob: bytes) -> None:
    (tmp_path / "shot.toml").write_bytes(MINIMAL.encode() + blob)
    try:
        load_shot(tmp_path)
    except ConfigError as exc:
        assert "\n" not in str(exc)


def test21_a_scene_path_with_a_nul_character_is_a_config_error(tmp_path: Path) -> None:
    """No file system takes a NUL in a path; left to the OS it was an internal ValueError."""
    shot = write_shot(tmp_path / "nul", MINIMAL.replace('"scene.usda"', '"scene.usda\\u0000x"'))
    with pytest.raises(ConfigError, match=r"shot\.scene.*without NUL"):
        load_shot(shot)


def test22_a_byte_order_mark_is_read_as_the_same_shot(tmp_path: Path) -> None:
    """Notepad and other Windows editors save UTF-8 with a BOM; the shot must read the same as
    without it, not fail with a syntax error at 1:1."""
    plain = load_shot(write_shot(tmp_path / "plain", MINIMAL + "[snow]\ntemperature_c = -8.0\n"))
    marked = tmp_path / "bom" / "shot.toml"
    marked.parent.mkdir()
    marked.write_bytes(b"\xef\xbb\xbf" + (MINIMAL + "[snow]\ntemperature_c = -8.0\n").encode())
    assert load_shot(marked).to_dict() == plain.to_dict()


def test23_a_scene_given_for_the_shot_is_named_as_such(tmp_path: Path) -> None:
    """`snowpipe sim scene.usda` is an easy slip; a "TOML syntax error at 1:1" in a USD file
    would send the user looking for a typo."""
    scene = tmp_path / "scene.usda"
    scene.write_text("#usda 1.0\\n")
    with pytest.raises(ConfigError, match=re.escape(f"{scene}: a USD scene, not a shot; give the shot folder")):
        load_shot(scene)


def test24_an_integer_too_large_for_a_float_is_a_config_error(tmp_path: Path) -> None:
    """TOML integers are unbounded: a 400-digit fps was an internal OverflowError (exit 1)."""
    path = shot_with(tmp_path, "shot", "fps", "9" * 400)
    with pytest.raises(ConfigError, match=r"shot\.fps = 9{20}.*\.\.\.: expected a finite number in \[1, 1000\]"):
        load_shot(path)


def test25_misplaced_keys_get_the_section_they_belong_to(tmp_path: Path) -> None:
    """A key that exists, in another section, is the likelier slip than a near spelling here:
    [grid] fluid_resolution is the wind's (grid.resolution would change the level set), and a
    key above every [section] header is not a section."""
    with pytest.raises(ConfigError, match=r"unknown key grid\.fluid_resolution = 3; did you mean wind\.fluid_resolution\?"):
        load_shot(shot_with(tmp_path / "a", "grid", "fluid_resolution", "3"))
    with pytest.raises(ConfigError, match=r"unknown key render\.seed = 3; did you mean snow\.seed\?"):
        load_shot(shot_with(tmp_path / "b", "render", "seed", "3"))
    path = write_shot(tmp_path / "c", "resolution = 64\n" + MINIMAL)
    with pytest.raises(ConfigError, match=r"key resolution = 64 outside any \[section\]; did you mean grid\.resolution"):
        load_shot(path)


def test26_a_set_text_key_takes_the_typed_text(tmp_path: Path) -> None:
    """`--set shot.name=101` names the shot "101": TOML would read 101 as a number, which a name
    key then refused with a pattern that 101 matches."""
    path = write_shot(tmp_path, MINIMAL)
    assert load_shot(path, ["shot.name=101"]).shot.name == "101"
    assert load_shot(path, ["shot.name=2024-01-01"]).shot.name == "2024-01-01"


def test27_a_folder_named_shot_toml_is_named_as_a_folder(tmp_path: Path) -> None:
    (tmp_path / "shot.toml").mkdir()
    for given in (tmp_path, tmp_path / "shot.toml"):
        with pytest.raises(ConfigError) as err:
            load_shot(given)
        assert str(err.value) == f"{tmp_path / 'shot.toml'}: a folder, not a shot config file (give a shot folder or its shot.toml)"


def test28_a_log_law_below_its_roughness_is_refused(tmp_path: Path) -> None:
    """u* = kappa U / ln(z / z0) is meaningless for z <= z0 (it came out negative in stats.json)."""
    path = write_shot(tmp_path, MINIMAL + '[wind]\nmode = "constant"\nvelocity_mps = [6, 0, 0]\n'
                                          'reference_height_m = 0.0001\n[drift]\nmode = "saltation"\nroughness_m = 0.1\n')
    with pytest.raises(ConfigError, match=r"wind\.reference_height_m = 0\.0001 is not above drift\.roughness_m = 0\.1"):
        load_shot(path)


def test29_wind_settings_that_nothing_reads_are_named(tmp_path: Path) -> None:
    """A velocity under wind.mode = "none" and saltation in calm air do nothing; each is named
    once, and a shot that uses its wind gets no such line."""
    path = write_shot(tmp_path, MINIMAL + '[wind]\nvelocity_mps = [3, 0, 0]\n[drift]\nmode = "saltation"\n')
    lines = config.ignored_settings(load_shot(path))
    assert len(lines) == 2
    assert "wind.velocity_mps = [3.0, 0.0, 0.0] does nothing with wind.mode = 'none'" in lines[0]
    assert "drift.mode = 'saltation' in calm air does nothing" in lines[1]
    assert config.ignored_settings(load_shot(path, ["wind.mode=constant"])) == []
