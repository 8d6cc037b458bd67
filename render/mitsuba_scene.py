"""The Mitsuba side: in-memory meshes, a sun and sky, one camera, and in-place updates.

Meshes go to Mitsuba as ``mi.Mesh`` objects filled through ``mi.traverse`` (no temporary
files). Between frames the scene is kept: camera and meshes are updated through
``mi.traverse``. JIT variants (llvm, cuda) accept arrays of a new size there, so changing
snow topology is an update too; scalar_rgb cannot resize a mesh, so a topology change
rebuilds the scene in that variant (cheap next to the render itself).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from render import backend, camera
from render.settings import RenderSettings
from render.usdscene import CameraPose, TriMesh

log = logging.getLogger(__name__)

# Bounces: diffuse snow under a sun and sky converges well before this.
MAX_DEPTH = 6
# Samples per pixel of the snow matte pass (one primary and one shadow ray each). The film's
# Gaussian filter spreads every sample over 5 x 5 pixels, so 4 give smooth edges, and the pass
# costs under a tenth of a 64-spp beauty in a JIT variant. The scalar variant runs the pass in
# Python, one sample at a time, so it takes 2.
MATTE_SPP_JIT, MATTE_SPP_SCALAR = 4, 2
# "Sunlit" for exposure metering: the sun reaches the snow within 60 degrees of its normal,
# so the snow gets at least half of the sun's full irradiance.
SUNLIT_MIN_COS = 0.5
_MATTE_CLASSES: dict[str, type] = {}


@dataclass
class _MeshSlot:
    name: str
    mesh: Any  # mi.Mesh
    color: tuple[float, float, float]
    points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    smooth: bool  # built with vertex normals; Mitsuba cannot add or drop them in place


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    # A static scene hands the same arrays every frame: identity skips the O(n) compare.
    return a is b or np.array_equal(a, b)


def _same_pose(a: CameraPose, b: CameraPose | None) -> bool:
    return b is not None and all(np.array_equal(x, y) for x, y in zip(
        (a.origin, a.target, a.up, a.fov_x_deg, a.near, a.far),
        (b.origin, b.target, b.up, b.fov_x_deg, b.near, b.far)))


def _same_normals(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and _same_array(a, b))


def _smooth(name: str, mesh: TriMesh) -> bool:
    # The snow is always smooth: Mitsuba recomputes area-weighted normals from the points when a
    # snow mesh comes without published ones (older output), or is an empty speck.
    return name == "snow" or mesh.normals is not None


def _filled(mesh: TriMesh, anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Points, faces and vertex normals (or None) for Mitsuba. Mitsuba meshes need a triangle:
    an empty one becomes a speck that no ray finds.

    The speck is non-degenerate (a zero-area one has no normal and makes Mitsuba warn) and
    about a millionth of the anchor's distance from the origin across.
    """
    if not mesh.is_empty:
        return mesh.points, mesh.faces, mesh.normals
    size = 1e-6 * max(1.0, float(np.abs(anchor).max()))
    speck = anchor[None].astype(np.float32) + np.array([[0, 0, 0], [size, 0, 0], [0, size, 0]], np.float32)
    return speck, np.array([[0, 1, 2]], np.uint32), None


def _matte_integrator(mi: ModuleType, variant: str, sun_direction: np.ndarray) -> Any:
    """A sampling integrator whose "radiance" is (snow, sunlit snow, 0) at the primary hit.

    Rendered through the shot's own sensor and film, its R channel is the snow's coverage of
    each pixel with the beauty's reconstruction filter: the matte lines up with the beauty.
    """
    import drjit as dr

    if variant not in _MATTE_CLASSES:
        class SnowMatte(mi.SamplingIntegrator):  # type: ignore[misc, name-defined]
            snow: Any = None
            sun: Any = None

            def sample(self, scene: Any, sampler: Any, ray: Any, medium: Any = None,
                       active: Any = True) -> tuple[Any, Any, list]:
                si = scene.ray_intersect(ray, active)
                snow = si.is_valid() & (si.shape == self.snow)
                # Face the viewer (snow is drawn two-sided), then ask whether the sun sees it.
                normal = dr.select(dr.dot(si.n, ray.d) > 0, -si.n, si.n)
                facing = snow & (dr.dot(normal, self.sun) >= SUNLIT_MIN_COS)
                shadowed = scene.ray_test(si.spawn_ray(self.sun), facing)
                lit = dr.select(shadowed, 0.0, dr.select(facing, 1.0, 0.0))
                return mi.Color3f(dr.select(snow, 1.0, 0.0), lit, 0.0), True, []

        _MATTE_CLASSES[variant] = SnowMatte
    # Mitsuba warns that a Python integrator is slow in scalar variants; the pass there is
    # small on purpose (MATTE_SPP_SCALAR), so the warning would only worry a reader.
    level = mi.log_level()
    mi.set_log_level(mi.LogLevel.Error)
    try:
        integrator = _MATTE_CLASSES[variant](mi.Properties())
    finally:
        mi.set_log_level(level)
    integrator.sun = mi.Vector3f(*[float(v) for v in sun_direction])
    return integrator


class SceneRenderer:
    """Holds one Mitsuba scene for a shot and re-renders it as geometry and camera change.

    ``meshes`` are named (``"snow"``, ``"scene_0"``, ...): the same names across frames let
    the renderer update in place instead of rebuilding.
    """

    def __init__(self, settings: RenderSettings, up_axis: str, threads: int | None = None) -> None:
        self.settings = settings
        self.up_axis = up_axis
        self.mi: ModuleType
        self.mi, self.variant = backend.activate(settings.variant, threads)
        self._scene: Any = None
        self._slots: dict[str, _MeshSlot] = {}
        self._pose: CameraPose | None = None
        self.rebuilds = 0  # how often a whole scene was loaded (tests and the bench read it)
        self._matte = _matte_integrator(self.mi, self.variant, self._sun_direction())

    @property
    def resizable(self) -> bool:
        return not self.variant.startswith("scalar")

    # -- building --------------------------------------------------------------------------

    def _bsdf(self, color: tuple[float, float, float]) -> Any:
        # diffuse is one-sided; scene normals face either way, so shade both sides alike.
        return self.mi.load_dict({"type": "twosided", "material": {
            "type": "diffuse", "reflectance": {"type": "rgb", "value": list(color)}}})

    def _new_mesh(self, name: str, mesh: TriMesh, points: np.ndarray, faces: np.ndarray,
                  normals: np.ndarray | None, smooth: bool) -> Any:
        props = self.mi.Properties()
        props["bsdf"] = self._bsdf(mesh.color)
        shape = self.mi.Mesh(name, len(points), len(faces), props, smooth, False)
        params = self.mi.traverse(shape)
        self._assign(params, "", points, faces, normals)
        return shape

    @staticmethod
    def _assign(params: Any, prefix: str, points: np.ndarray, faces: np.ndarray, normals: np.ndarray | None) -> None:
        """Set a mesh's arrays. Shading normals only bend the shading frame: the geometric
        normal, which the twosided BSDF and the matte pass test against, still comes from the
        faces. A smooth mesh given no normals gets Mitsuba's own, recomputed from the points."""
        # type(params[key]) is the variant's own array type (llvm Float, scalar ArrayXf, ...).
        arrays = {"vertex_positions": (points, np.float32), "faces": (faces, np.uint32)}
        if normals is not None:
            arrays["vertex_normals"] = (normals, np.float32)
        for key, (values, dtype) in arrays.items():
            params[prefix + key] = type(params[prefix + key])(np.ascontiguousarray(values, dtype).reshape(-1))
        params.update()

    def _sensor(self, pose: CameraPose) -> dict[str, Any]:
        width, height = self.settings.resolution
        return {
            "type": "perspective", "fov": pose.fov_x_deg, "fov_axis": "x",
            "near_clip": pose.near, "far_clip": pose.far,
            "to_world": self.mi.ScalarTransform4f().look_at(
                origin=[float(v) for v in pose.origin], target=[float(v) for v in pose.target],
                up=[float(v) for v in pose.up]),
            "film": {"type": "hdrfilm", "width": width, "height": height, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": self.settings.spp},
        }

    def _sun_direction(self) -> np.ndarray:
        """Unit vector from the scene towards the sun, stage axes."""
        s = self.settings
        return camera.direction(self.up_axis, s.sun_elevation_deg, s.sun_azimuth_deg)

    def _build(self, meshes: dict[str, TriMesh], pose: CameraPose, anchor: np.ndarray) -> None:
        s = self.settings
        sun_dir = self._sun_direction()
        scene: dict[str, Any] = {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": MAX_DEPTH},
            "sensor": self._sensor(pose),
            # Mitsuba's direction is where the light travels: from the sun towards the scene.
            "sun": {"type": "directional", "direction": [float(-v) for v in sun_dir],
                    "irradiance": s.sun_irradiance},
            "sky": {"type": "constant", "radiance": s.sky_radiance},
        }
        self._slots = {}
        for name, mesh in meshes.items():
            points, faces, normals = _filled(mesh, anchor)
            smooth = _smooth(name, mesh)
            shape = self._new_mesh(name, mesh, points, faces, normals, smooth)
            self._slots[name] = _MeshSlot(name, shape, mesh.color, points, faces, normals, smooth)
            scene[name] = shape
        self._scene = self.mi.load_dict(scene)
        self._pose = pose
        self.rebuilds += 1
        log.debug("built Mitsuba scene: %d meshes, %d triangles", len(meshes),
                  sum(len(s.faces) for s in self._slots.values()))

    # -- updating --------------------------------------------------------------------------

    def _can_update(self, meshes: dict[str, TriMesh], anchor: np.ndarray) -> bool:
        if self._scene is None or set(meshes) != set(self._slots):
            return False
        for name, mesh in meshes.items():
            slot = self._slots[name]
            points, faces, _ = _filled(mesh, anchor)
            if slot.color != mesh.color or slot.smooth != _smooth(name, mesh):
                return False  # a new albedo means a new BSDF object, new normals a new mesh: rebuild
            if not self.resizable and (len(points) != len(slot.points) or len(faces) != len(slot.faces)):
                return False
        return True

    def update(self, meshes: dict[str, TriMesh], pose: CameraPose) -> None:
        """Make the scene show ``meshes`` from ``pose``, updating in place where possible."""
        anchor = next((m.points[0] for m in meshes.values() if not m.is_empty), np.zeros(3, np.float32))
        if not self._can_update(meshes, anchor):
            self._build(meshes, pose, anchor)
            return
        params = self.mi.traverse(self._scene)
        for name, mesh in meshes.items():
            slot = self._slots[name]
            points, faces, normals = _filled(mesh, anchor)
            if (_same_array(points, slot.points) and _same_array(faces, slot.faces)
                    and _same_normals(normals, slot.normals)):
                continue
            self._assign(params, f"{name}.", points, faces, normals)
            slot.points, slot.faces, slot.normals = points, faces, normals
        if not _same_pose(pose, self._pose):
            self._set_camera(params, pose)

    def _set_camera(self, params: Any, pose: CameraPose) -> None:
        params["sensor.to_world"] = self.mi.ScalarTransform4f().look_at(
            origin=[float(v) for v in pose.origin], target=[float(v) for v in pose.target],
            up=[float(v) for v in pose.up])
        params["sensor.x_fov"] = pose.fov_x_deg
        params["sensor.near_clip"] = pose.near
        params["sensor.far_clip"] = pose.far
        params.update()
        self._pose = pose

    def render(self, seed: int) -> np.ndarray:
        """Linear RGB, (height, width, 3) float32."""
        image = self.mi.render(self._scene, spp=self.settings.spp, seed=int(seed) & 0xFFFFFFFF)
        return np.array(image, dtype=np.float32)[..., :3]

    def render_matte(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """``(snow, sunlit)``, each ``(height, width)`` float32 in [0, 1]: how much of each
        pixel the snow covers, and how much of it is snow the sun lights (``SUNLIT_MIN_COS``)."""
        slot = self._slots.get("snow")
        height, width = self.settings.resolution[1], self.settings.resolution[0]
        if slot is None:
            return np.zeros((height, width), np.float32), np.zeros((height, width), np.float32)
        scalar = self.variant.startswith("scalar")
        self._matte.snow = slot.mesh if scalar else self.mi.ShapePtr(slot.mesh)
        spp = min(self.settings.spp, MATTE_SPP_SCALAR if scalar else MATTE_SPP_JIT)
        image = np.array(self.mi.render(self._scene, integrator=self._matte, spp=spp,
                                        seed=int(seed) & 0xFFFFFFFF), dtype=np.float32)
        return np.clip(image[..., 0], 0.0, 1.0), np.clip(image[..., 1], 0.0, 1.0)
