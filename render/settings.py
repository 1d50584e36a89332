"""Render settings (the ``[render]`` config table) and the rendered frame."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .multiscatter import MultipleScattering

METHODS = ("zbuffer", "raytrace")
COMPOSITES = ("auto", "slices", "rays", "segments")
SHADINGS = ("auto", "voxel", "ray")
SHADOW_SPACINGS = (1, 2)
RAYTRACE_DENSITIES = ("exact", "grid")
QUALITIES = ("default", "draft", "high", "auto")  # render/lod.py


@dataclass
class RenderSettings:
    """method : "zbuffer" (the paper's shadow-buffer sweep) or "raytrace" (brute-force
        shadow rays at every eye sample, the reference).
    step : eye-ray step as a fraction of the smallest voxel size of the volumes a ray meets.
    shadow_step : shadow-ray step of "raytrace", as a fraction of the voxel size.
    shadow_spacing : voxels between neighbouring light rays of a directional light's sweep
        in "zbuffer", across the light: 1 (a ray per voxel) or 2 (a quarter of the rays, the
        shadow bilinear between them: a faster sweep, and shadow detail finer than 2 voxels
        blurred; point lights always sweep every voxel).
    pixels_per_voxel : "zbuffer" composites at the volumes' own resolution: this many image
        samples per voxel footprint at the nearest box, then warps (bilinear, read at each
        pixel's centre) to the output; by rays never more samples than output pixels (then
        the pixel centres themselves), by slices as many whatever the output's size. 0
        composites at the output resolution.
    min_transmittance : eye rays stop once their transmittance falls below this.
    composite : how "zbuffer" composites toward the camera (render/composite.py): "slices"
        (shear-warp, plane by plane: one volume seen from outside), "rays" (an eye ray per
        composite pixel: any scene), "segments" (bolts drawn straight into the image, each
        pixel integrating their emission along its ray, over the other volumes composited
        without them by "auto", dimmed by their transmittance from the eye:
        render/segments.py, SegmentImage, image_bolts), or "auto": "segments" where it
        applies (any bolt), the rest "slices" where that applies, else "rays". "slices" and
        "rays" composite bolts from their grids with the rest.
    shading : where "zbuffer" turns the light sweep's transmittance into scattered light:
        "voxel" (a pass over the grid after each light's sweep: any lights and materials),
        "ray" (in the slice compositor, the phase function once per eye ray: one volume
        composited by slices under one directional light, no surface terms), or "auto",
        "ray" where it applies. The same light either way, up to interpolation.
    raytrace_density : what "raytrace" samples: "exact", each volume's own density at the
        sample (metaball particles themselves, not the grid they are splatted into: the
        reference for the whole method, texture build included), or "grid", the voxel grids
        "zbuffer" renders, trilinear (the reference for the light sweep and compositing
        alone). The same for volumes given as grids.
    quality : "default" (the settings above and each volume's resolution as given),
        "draft" or "high" (fixed presets), or "auto": per frame, the cheapest resolution of
        each provider volume and pixels_per_voxel, step and shadow_spacing predicted within
        ``tolerance`` of a converged raytrace; volumes out of sight are not rendered unless
        they shadow what is seen ("zbuffer" only; render/lod.py, docs/lod.md).
    tolerance : the relative RMS error "auto" aims under, in (0, 1).
    thick_voxels : "zbuffer" shades each voxel's light as the eye sees it through the voxel
        (kernels/shade.h, eye_weighted_transmittance): where a voxel's optical depth is well
        above 1 the light reaches only a skin of it, which the light at its centre misses
        (a thick medium renders black: docs/accuracy.md). A pass over the occupied bricks
        per light and frame: off by default (on the cumulus at 500x424, 0.25-0.5 s against
        a 0.05 s sweep, the shared machine).
    multiple_scattering : :class:`~skyfire.render.multiscatter.MultipleScattering` (or its
        config table ``{octaves = 3, a = ..., b = ..., c = ...}``): light scattered many times
        approximated by octaves of single scattering, in every method and way of shading;
        the default, one octave, is single scattering.
    """

    method: str = "zbuffer"
    step: float = 1.0
    shadow_step: float = 1.0
    shadow_spacing: int = 1
    pixels_per_voxel: float = 1.0
    min_transmittance: float = 1e-4
    composite: str = "auto"
    shading: str = "auto"
    raytrace_density: str = "exact"
    quality: str = "default"
    tolerance: float = 0.02
    thick_voxels: bool = False
    multiple_scattering: MultipleScattering = field(default_factory=MultipleScattering)

    def __post_init__(self):
        self.multiple_scattering = MultipleScattering.from_spec(self.multiple_scattering)
        if self.method not in METHODS:
            raise ValueError(f"'method' must be one of {list(METHODS)}, got {self.method!r}")
        if self.composite not in COMPOSITES:
            raise ValueError(f"'composite' must be one of {list(COMPOSITES)}, got {self.composite!r}")
        if self.raytrace_density not in RAYTRACE_DENSITIES:
            raise ValueError(f"'raytrace_density' must be one of {list(RAYTRACE_DENSITIES)}, "
                             f"got {self.raytrace_density!r}")
        if self.shading not in SHADINGS:
            raise ValueError(f"'shading' must be one of {list(SHADINGS)}, got {self.shading!r}")
        for name in ("step", "shadow_step"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 < v <= 4):
                raise ValueError(f"'{name}' must be in (0, 4] voxels, got {v}")
        if self.shadow_spacing not in SHADOW_SPACINGS or isinstance(self.shadow_spacing, bool):
            raise ValueError(f"'shadow_spacing' must be one of {list(SHADOW_SPACINGS)} voxels, got {self.shadow_spacing!r}")
        if not (np.isfinite(self.pixels_per_voxel) and self.pixels_per_voxel >= 0):
            raise ValueError(f"'pixels_per_voxel' must be >= 0, got {self.pixels_per_voxel}")
        if self.quality not in QUALITIES:
            raise ValueError(f"'quality' must be one of {list(QUALITIES)}, got {self.quality!r}")
        if isinstance(self.tolerance, bool) or not (np.isfinite(self.tolerance) and 0 < self.tolerance < 1):
            raise ValueError(f"'tolerance' must be a relative RMS error in (0, 1), got {self.tolerance!r}")
        if not isinstance(self.thick_voxels, (bool, np.bool_)):
            raise ValueError(f"'thick_voxels' must be true or false, got {self.thick_voxels!r}")
        if not 0 <= self.min_transmittance < 1:
            raise ValueError(f"'min_transmittance' must be in [0, 1), got {self.min_transmittance}")

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class Frame:
    """rgba : (height, width, 4) float32, linear, premultiplied; alpha = 1 - transmittance
    along the eye ray. timings : seconds per stage. metadata : what went into the frame.
    aovs : the beauty's layers, float32, any of
        "emission" (H, W, 3): emitted light reaching the eye (self-luminous media),
        "scatter" (H, W, 3): light scattered toward the eye (lights and ambient),
        "transmittance" (H, W, 1): along the eye ray through every volume,
        "depth" (H, W, 1): world distance along the eye ray to where its opacity first
        passes 0.5, +inf where it never does;
        with rgba[..., :3] = scatter + emission + background * transmittance (the scene's
        background, or with a sky light the sky's radiance along each pixel's eye ray)."""

    rgba: np.ndarray
    timings: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    aovs: dict = field(default_factory=dict)


AOVS = ("scatter", "emission", "transmittance", "depth")  # Frame.aovs's layers


def aov_layers(aov: np.ndarray, shape: tuple) -> dict:
    """Frame.aovs from a kernel's AOV records, aov : (n, 8) float32 per pixel (scatter
    r, g, b, transmittance, emission r, g, b, depth: kernels/march.h, store_gathered), as
    arrays of `shape` (height, width) plus their channels."""
    a = aov.reshape(*shape, 8)
    return {"scatter": a[..., 0:3], "transmittance": a[..., 3:4], "emission": a[..., 4:7], "depth": a[..., 7:8]}
