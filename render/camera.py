"""The automatic cameras: a turntable orbit and a fixed buildup view that frame a bound fully."""
from __future__ import annotations

import math

import numpy as np

from render.usdscene import CameraPose, up_vector

# Field of view of the automatic camera, across the image's smaller side.
AUTO_FOV_DEG = 35.0
# Extra room around the bounding sphere so the silhouette never touches the frame edge.
FRAMING_MARGIN = 1.08
# The buildup sequence looks from a three-quarter view (degrees of orbit azimuth).
BUILDUP_AZIMUTH_DEG = 30.0


def horizontal_axes(up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    """Two horizontal unit vectors that, with the up vector, form a right-handed frame."""
    if up_axis == "Y":
        return np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    return np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])


def direction(up_axis: str, elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector at ``elevation`` above the horizontal plane, ``azimuth`` around the up axis."""
    first, second = horizontal_axes(up_axis)
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return math.cos(el) * (math.cos(az) * first + math.sin(az) * second) + math.sin(el) * up_vector(up_axis)


def fov_x_for(aspect: float, fov_smaller_deg: float = AUTO_FOV_DEG) -> float:
    """Horizontal field of view whose smaller image side spans ``fov_smaller_deg``."""
    if aspect >= 1.0:  # wider than tall: the vertical side is the smaller one
        half_v = math.radians(fov_smaller_deg) / 2.0
        return math.degrees(2.0 * math.atan(math.tan(half_v) * aspect))
    return fov_smaller_deg


def orbit(bound: tuple[np.ndarray, np.ndarray], up_axis: str, elevation_deg: float,
          azimuth_deg: float, aspect: float) -> CameraPose:
    """A camera on a sphere around ``bound`` (stage units) that keeps the whole box in frame.

    The box's bounding sphere of radius r fits a cone of half-angle a at distance r / sin(a),
    with a the half field of view across the image's smaller side.
    """
    lo, hi = bound
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
    half_angle = math.radians(AUTO_FOV_DEG) / 2.0
    distance = FRAMING_MARGIN * radius / math.sin(half_angle)
    origin = center + distance * direction(up_axis, elevation_deg, azimuth_deg)
    return CameraPose(origin, center, up_vector(up_axis), fov_x_for(aspect),
                      near=max(distance - radius, distance * 1e-3) * 0.5, far=(distance + radius) * 2.0)


def turntable_angle(index: int, count: int) -> float:
    """Degrees of orbit for turntable frame ``index`` (0-based) of ``count`` frames."""
    return 360.0 * index / count


def project(pose: CameraPose, point: np.ndarray, width: int, height: int) -> tuple[float, float]:
    """Pixel (column, row) where ``point`` (stage space) lands in a ``pose`` image.

    Matches Mitsuba's perspective sensor with ``fov_axis="x"``: row 0 is the top of the image.
    """
    forward = pose.target - pose.origin
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, pose.up)
    right = right / np.linalg.norm(right)
    up = np.cross(right, forward)
    d = np.asarray(point, dtype=np.float64) - pose.origin
    depth = float(d @ forward)
    tan_x = math.tan(math.radians(pose.fov_x_deg) / 2.0)
    tan_y = tan_x * height / width
    u = 0.5 + 0.5 * float(d @ right) / (depth * tan_x)
    v = 0.5 - 0.5 * float(d @ up) / (depth * tan_y)
    return u * width, v * height
