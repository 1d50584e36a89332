"""A volume's reconstruction filter (`filter_type`, render/scene.py FILTERS; kernels/common.h
sample_grid8_cubic, kernels/medium.h grid_density8 / volume_emission8; the twin
render/reference.py sample_grid): analytic fields first, then the kernel against its twin
on odd sizes, then a small explosion against a converged raytrace of its particles."""
import dataclasses

import numpy as np
import pytest

from skyfire.render import Camera, ConstantEmission, Material, RenderSettings, Scene, Volume
from skyfire.render import reference as ref
from skyfire.render.gpu_scene import pack_scene
from skyfire.render.metrics import relative_rms as rrms

from .test_kernels import close
from .test_medium import CAM, FIRES, SUN, smoky_glow
from .tolerances import (CUBIC_FILTER_EXACT_RTOL, CUBIC_FILTER_EXPLOSION_RRMS, CUBIC_SLICES_VS_RAYTRACE_RRMS,
                         CUBIC_TWIN_EXACT_RTOL, HOMOGENEOUS_EXACT_RTOL, RAYTRACE_CONVERGED_RRMS)

RAYTRACE = RenderSettings(method="raytrace")


def cubic(volume: Volume) -> Volume:
    return dataclasses.replace(volume, filter_type="catmull_rom")


def quadratic_grid(shape=(7, 6, 9)):
    """(nz, ny, nx) float64 samples of a positive quadratic in the voxel index, and the field."""
    def field(p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        return 5.0 + 0.3 * (x - 3.7) ** 2 + 0.2 * x * y - 0.1 * z + 0.15 * (z - 2.0) ** 2
    z, y, x = np.meshgrid(*[np.arange(n, dtype=np.float64) for n in shape], indexing="ij")
    return field(np.stack([x, y, z], -1)), field


def test_catmull_rom_reproduces_quadratic_fields_where_its_taps_lie_inside():
    grid, field = quadratic_grid()
    rng = np.random.default_rng(1)
    # interior: all 4 taps along each axis inside the grid (index 1 .. n - 2)
    p = rng.uniform([1, 1, 1], [9 - 2, 6 - 2, 7 - 2], (200, 3))
    np.testing.assert_allclose(ref.sample_grid(grid, p, "catmull_rom"), field(p), rtol=CUBIC_TWIN_EXACT_RTOL)
    # trilinear is exact for linear fields only: the same points are off
    assert np.abs(ref.sample_grid(grid, p) - field(p)).max() > 1e-3
    # at the voxel centres both interpolate, to the edges included
    centres = np.stack(np.meshgrid(np.arange(9.0), np.arange(6.0), np.arange(7.0), indexing="ij"), -1).reshape(-1, 3)
    np.testing.assert_allclose(ref.sample_grid(grid, centres, "catmull_rom"), field(centres), rtol=CUBIC_TWIN_EXACT_RTOL)


def test_catmull_rom_is_clamped_at_zero_below_a_steep_edge():
    # a step from 0 to 1: the cubic's negative lobe would dip below 0 beside it
    grid = np.zeros((5, 5, 8))
    grid[..., 4:] = 1.0
    p = np.stack([np.linspace(0, 7, 141), np.full(141, 2.0), np.full(141, 2.0)], -1)
    values = ref.sample_grid(grid, p, "catmull_rom")
    assert values.min() == 0.0
    weights = ref.cubic_weights(np.float64(0.5))
    assert weights[0] < 0  # the lobe the clamp removes
    assert ref.sample_grid(grid, np.array([2.5, 2.0, 2.0]), "catmull_rom") == 0.0


def test_the_kernel_reconstructs_a_quadratic_field_exactly(renderer):
    # an emission-only medium j = density (nothing absorbs): the centre pixel's ray along z
    # at x = y = 0 world, halfway between voxel centres in x and y, sees density
    # a + b x^2 + c y, constant along z: the picture is 2 (a + b x^2 + c y) exactly; trilinear
    # averages the two voxels beside x = 0, b (h / 2)^2 brighter
    shape, a, b, c = (6, 8, 8), 1.0, 3.0, 0.5
    h = 2.0 / shape[2]
    x = -1 + h * (np.arange(shape[2]) + 0.5)
    y = -1 + h * (np.arange(shape[1]) + 0.5)
    density = np.broadcast_to(a + b * x[None, None, :] ** 2 + c * y[None, :, None], shape).astype(np.float32)
    vol = Volume(density.copy(), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=0.0, blend="add", emission=ConstantEmission([1.0, 1.0, 1.0])))
    centre = Camera([0, 0, -6], [0, 0, 0], fov_y=2, width=3, height=3)
    exact = 2 * a
    got = {f: renderer.render(Scene(centre, [dataclasses.replace(vol, filter_type=f)], []), RAYTRACE).rgba[1, 1, :3]
           for f in ("trilinear", "catmull_rom")}
    np.testing.assert_allclose(got["catmull_rom"], exact, rtol=CUBIC_FILTER_EXACT_RTOL)
    np.testing.assert_allclose(got["trilinear"], 2 * (a + b * (h / 2) ** 2), rtol=HOMOGENEOUS_EXACT_RTOL)


# zbuffer's compositors: by rays; by slices on the voxel planes (bicubic in the slice,
# lit per ray: one sun), and between them (step 0.7: 4 slices each, lit per voxel)
WAYS = {"raytrace": RAYTRACE, "rays": RenderSettings(composite="rays", pixels_per_voxel=0),
        "slices": RenderSettings(composite="slices", pixels_per_voxel=2),
        "slices between planes": RenderSettings(composite="slices", pixels_per_voxel=2, step=0.7, shading="voxel")}


@pytest.mark.parametrize("case", ["physical", "smoke and emission channel"])
@pytest.mark.parametrize("way", list(WAYS))
def test_cubic_kernels_match_twins(renderer, case, way):
    vols = [cubic(v) for v in (FIRES["physical"]() if case == "physical" else [smoky_glow()])]
    scene = Scene(CAM, vols, [SUN], background=[0.05, 0.1, 0.2])
    settings = WAYS[way]
    twin = ref.raytrace_reference if way == "raytrace" else ref.zbuffer_reference
    expected = twin(pack_scene(scene), settings)
    trilinear = twin(pack_scene(dataclasses.replace(
        scene, volumes=[dataclasses.replace(v, filter_type="trilinear") for v in vols])), settings)
    assert np.abs(expected - trilinear).max() > 0.02  # the filter shows
    close(renderer.render(scene, settings).rgba, expected)


def test_filter_type_errors_name_it(tmp_path):
    with pytest.raises(ValueError, match="'filter_type' must be one of"):
        dataclasses.replace(smoky_glow(), filter_type="bicubic")
    from .test_config import config_error
    from .test_explosion_render import SMALL, write
    path = write(tmp_path, {**SMALL, "filter_type": "cubic"})
    assert "'filter_type' must be one of ['trilinear', 'catmull_rom'], got 'cubic'" in config_error(path)


def test_zbuffer_slices_match_converged_raytrace_with_the_cubic_filter(renderer, tmp_path):
    # the config's default compositor ("auto": slices), its planes between the voxel planes
    # (step 0.5), against raytrace of the same grid, both with the cubic filter
    from skyfire.pipelines.config import load_config

    from .test_explosion_render import SMALL, write
    scene, settings = load_config(write(tmp_path, {**SMALL, "time_offset": 0.5, "filter_type": "catmull_rom"})).scene(1)
    fine, finer = (renderer.render(scene, RenderSettings(method="raytrace", raytrace_density="grid", step=s,
                                                         shadow_step=s)).rgba for s in (0.25, 0.125))
    assert rrms(fine, finer) < RAYTRACE_CONVERGED_RRMS
    slices = dataclasses.replace(settings, pixels_per_voxel=4.0, step=0.5)
    frame = renderer.render(scene, slices)
    assert frame.metadata["composite"] == "slices"
    assert rrms(frame.rgba, finer) < CUBIC_SLICES_VS_RAYTRACE_RRMS
    # the filter is what passes: the same compositor trilinear is several times further off
    trilinear = dataclasses.replace(scene, volumes=[dataclasses.replace(scene.volumes[0], filter_type="trilinear")])
    assert rrms(renderer.render(trilinear, slices).rgba, finer) > 2 * CUBIC_SLICES_VS_RAYTRACE_RRMS


def test_a_small_explosion_nearer_its_particles_with_the_cubic_filter(renderer, tmp_path):
    # raytrace of the splatted grid against raytrace of the particles themselves (the
    # texture's error alone): 400 particles at 0.4 s on 48^3, trilinear 3.8 %, Catmull-Rom
    # 2.6 % (tolerances.py)
    from skyfire.pipelines.config import load_config

    from .test_explosion_render import SMALL, write
    scene, _ = load_config(write(tmp_path, {**SMALL, "time_offset": 0.4})).scene(1)
    exact = renderer.render(scene, RenderSettings(method="raytrace", step=0.5, shadow_step=0.5)).rgba
    grid = RenderSettings(method="raytrace", raytrace_density="grid", step=0.5, shadow_step=0.5)
    trilinear = rrms(renderer.render(scene, grid).rgba, exact)
    catmull_rom = rrms(renderer.render(dataclasses.replace(scene, volumes=[cubic(scene.volumes[0])]), grid).rgba,
                       exact)
    assert catmull_rom < CUBIC_FILTER_EXPLOSION_RRMS < trilinear, (catmull_rom, trilinear)
