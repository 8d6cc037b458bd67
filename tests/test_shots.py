"""Every shot in shots/ loads and its scene ingests with a sane bound (no simulation: fast).

Shots whose scene references ../shared (the licensed test assets, kept outside the repo) skip
with the reason when shared/ is not beside the repo. Expected sizes come from the assets'
README (bunny 1.0 m across resting on y=0, armadillo 0.200 m tall) and from the scenes' own
authored shapes (a unit sphere spans 2 m), never from what the code printed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from snowpipe.config import load_shot
from snowpipe.ingest import load_scene
from snowpipe.plumbing.resources import estimate, scale_refusals

REPO = Path(__file__).resolve().parents[1]
SHOTS_DIR = REPO / "shots"
SHARED = REPO.parent / "shared"
SHOTS = sorted(p.parent.name for p in SHOTS_DIR.glob("*/shot.toml"))

#: Known shots: (sim-frame height of the tallest object in metres, tolerance). Sim frame is Z up.
EXPECTED_HEIGHT_M = {
    "fig09_spheres_m2": (2.0, 0.01),
    "fig09_spheres_m8": (2.0, 0.01),
    "fig10_bunny": (0.99, 0.01),
    "fig11_statue": (0.200, 0.002),
}
#: Shots whose scene.usda authors a Sphere, Cylinder, Cone or Capsule (the others are meshes).
CURVED_SHOTS = {"demo", "fig09_spheres_m2", "fig09_spheres_m8"}
#: Table 2 of the paper: (resolution, r_wp in m, temperature in C).
TABLE2 = {
    "fig09_spheres_m2": (128, 0.05, -2.0),
    "fig09_spheres_m8": (128, 0.05, -8.0),
    "fig10_bunny": (128, 0.10, -5.0),
    "fig11_statue": (256, 0.02, -5.0),
}


def needs_shared(shot: str) -> bool:
    """True when the shot's scene names a path through shared/ (the test assets)."""
    cfg = load_shot(SHOTS_DIR / shot)
    return "shared/" in cfg.scene_path.read_text(errors="replace")


def skip_without_shared(shot: str) -> None:
    if needs_shared(shot) and not (SHARED / "assets").is_dir():
        pytest.skip(f"{shot} references ../shared/assets, which is not at {SHARED} (licensed assets, not in the repo)")


def test01_shots_found():
    assert SHOTS, f"no shots under {SHOTS_DIR}"
    for name in TABLE2:
        assert name in SHOTS, f"shots/{name} is missing"


@pytest.mark.parametrize("shot", SHOTS)
def test02_shot_loads(shot: str):
    cfg = load_shot(SHOTS_DIR / shot)
    assert cfg.shot.name == shot, "shot.name should match the folder, so out/<name> is unambiguous"
    assert cfg.scene_path.is_file(), f"{shot}: scene {cfg.scene_path} missing"
    assert cfg.scene_path.is_relative_to(SHOTS_DIR.resolve()), f"{shot}: the scene must be in shots/, so a clone has it"


@pytest.mark.parametrize("shot", SHOTS)
def test03_scene_ingests_with_sane_bounds(shot: str):
    skip_without_shared(shot)
    cfg = load_shot(SHOTS_DIR / shot)
    geometry = load_scene(cfg.scene_path)
    assert len(geometry.triangles) > 0
    assert np.isfinite(geometry.points).all()
    lo, hi = geometry.bounds()
    size = hi - lo
    assert (size[:2] > 0.0).all(), f"{shot}: no horizontal extent {size}"
    assert (size < 1000.0).all(), f"{shot}: bound {lo}..{hi} m is implausibly large (a unit error?)"
    # The guard rails (r_wp >= 1/4 voxel, <= 1e8 propagations) pass without --force.
    est = estimate(cfg, lo, hi, geometry.surface_area(), geometry.up_axis)
    assert [p for p in scale_refusals(cfg, est) if "memory" not in p] == []
    if shot in EXPECTED_HEIGHT_M:
        height, tol = EXPECTED_HEIGHT_M[shot]
        assert hi[2] == pytest.approx(height, abs=tol)
        assert lo[2] == pytest.approx(0.0, abs=tol), f"{shot}: the scene should rest on z = 0"


@pytest.mark.parametrize("shot", sorted(TABLE2))
def test04_paper_table2_settings(shot: str):
    cfg = load_shot(SHOTS_DIR / shot)
    resolution, r_wp, temperature = TABLE2[shot]
    assert cfg.grid.resolution == resolution
    assert cfg.snow.package_radius_m == pytest.approx(r_wp)
    assert cfg.snow.temperature_c == pytest.approx(temperature)
    assert cfg.snow.alpha == pytest.approx(0.8)  # paper section 5: alpha = 0.8 throughout
    assert cfg.wind.mode == "none"  # paper section 5: Figs. 9-11 use no wind field


@pytest.mark.parametrize("shot", ["fig10_bunny", "fig11_statue"])
def test05_asset_is_referenced_not_copied(shot: str):
    """The licensed assets must never be copied into the repo: the scene references them."""
    scene = (SHOTS_DIR / shot / "scene.usda").read_text()
    assert "../../../shared/assets/" in scene
    assert not list((SHOTS_DIR / shot).glob("*.usdc")) and not list((SHOTS_DIR / shot).glob("*.obj"))


def test06_ground_plane_where_the_paper_has_one():
    for shot, has_ground in (("fig09_spheres_m2", False), ("fig09_spheres_m8", False),
                             ("fig10_bunny", True), ("fig11_statue", True)):
        skip_without_shared(shot)
        geometry = load_scene(load_shot(SHOTS_DIR / shot).scene_path)
        assert any(p.endswith("/ground") for p in geometry.prim_paths) == has_ground, shot


@pytest.mark.parametrize("shot", SHOTS)
def test07_curved_gprims_are_tessellated_within_half_a_voxel(shot: str):
    """Issue 13: the one tessellation (snowpipe.geometry.tessellate, which the renderer draws
    too) must be fine enough that no facet shows: its chord error, r (1 - cos(pi/SEGMENTS) cos(pi/(2 RINGS)))
    for a sphere (the largest of the curved gprims), stays under half the shot's voxel."""
    from pxr import Usd, UsdGeom

    from snowpipe.plumbing.resources import voxel_size
    from snowpipe.geometry.tessellate import RINGS, SEGMENTS

    skip_without_shared(shot)
    cfg = load_shot(SHOTS_DIR / shot)
    lo, hi = load_scene(cfg.scene_path).bounds()
    half_voxel = 0.5 * voxel_size(cfg, lo, hi)
    stage = Usd.Stage.Open(str(cfg.scene_path))
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    sag = 1.0 - np.cos(np.pi / SEGMENTS) * np.cos(np.pi / (2 * RINGS))
    checked = []
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()):
        if not (prim.IsA(UsdGeom.Sphere) or prim.IsA(UsdGeom.Cylinder) or prim.IsA(UsdGeom.Cone)
                or prim.IsA(UsdGeom.Capsule)):
            continue
        scale = abs(np.linalg.det(np.array(cache.GetLocalToWorldTransform(prim))[:3, :3])) ** (1 / 3)
        radius_m = float(prim.GetAttribute("radius").Get()) * scale * mpu
        assert radius_m * sag < half_voxel, f"{prim.GetPath()}: chord error {radius_m * sag:.4g} m"
        checked.append(prim.GetPath())
    # The shots whose scenes author curved gprims (the demo's ball, Fig. 9's spheres) must have
    # had them checked: a traversal that found none would pass vacuously.
    assert bool(checked) == (shot in CURVED_SHOTS), checked
