"""Render settings: one frozen dataclass, shared by the CLI, ``snowpipe run`` and the farm."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

VARIANTS = ("auto", "cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")


@dataclass(frozen=True)
class RenderSettings:
    """How to light, frame and sample the published shot.

    Angles are degrees; the sun's elevation and azimuth are relative to the stage's up axis
    (elevation 90 = straight overhead, azimuth 0 = along the stage's first horizontal axis).
    ``sun_irradiance`` and ``sky_radiance`` are relative radiometric units (W/m^2, W/m^2/sr).
    """

    resolution: tuple[int, int] = (512, 512)  # width, height in pixels
    spp: int = 64  # samples per pixel
    turntable_frames: int = 48  # frames in one full orbit
    sun_elevation_deg: float = 45.0
    sun_azimuth_deg: float = 135.0
    sun_irradiance: float = 3.0
    sky_radiance: float = 0.4
    camera: str = ""  # a USD camera prim path, or "" for the automatic orbit / buildup camera
    camera_elevation_deg: float = 25.0  # the automatic camera's angle above the ground plane
    variant: str = "auto"  # auto | cuda_ad_rgb | llvm_ad_rgb | scalar_rgb
    seed: int = 0  # sampler seed; the same seed gives the same image
    fps: float = 24.0  # movie frame rate (does not change any pixel)

    def __post_init__(self) -> None:
        width, height = self.resolution
        if width < 1 or height < 1:
            raise ValueError(f"resolution must be positive, got {self.resolution}")
        if self.spp < 1:
            raise ValueError(f"spp must be >= 1, got {self.spp}")
        if self.turntable_frames < 1:
            raise ValueError(f"turntable_frames must be >= 1, got {self.turntable_frames}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if self.fps <= 0:
            raise ValueError(f"fps must be positive, got {self.fps}")

    def pixel_fields(self) -> dict[str, object]:
        """The fields that change pixels (everything but ``fps``), for the skip-if-done hash.

        ``variant`` stays in as requested ("auto"), not as resolved: a farm that mixes GPU and
        CPU nodes must not re-render every frame just because another node picked another backend.
        """
        fields = dataclasses.asdict(self)
        fields.pop("fps")
        fields["resolution"] = list(self.resolution)
        return fields

    def replace(self, **changes: object) -> RenderSettings:
        return dataclasses.replace(self, **changes)
