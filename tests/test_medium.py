"""One medium model (kernels/medium.h, render/medium.py): channels and emission types,
every kernel against its twin on odd sizes, and closed forms."""
import numpy as np
import pytest

from skyfire.render import (ChannelEmission, Camera, DirectionalLight, Material, RenderSettings, Scene, Volume)
from skyfire.render import reference as ref
from skyfire.render.gpu_scene import pack_scene

from .conftest import smooth_density
from .test_kernels import close

CAM = Camera([0.4, 0.2, -4.5], [0, 0, 0], fov_y=35, width=21, height=17)
SUN = DirectionalLight([0.3, -1, 0.5], [3, 3, 3])
SHAPE = (13, 11, 17)


def emission_grid(seed=2) -> np.ndarray:
    """(nz, ny, nx, 3) RGB radiance per world unit: a smooth blob, a colour per channel."""
    return np.stack([smooth_density(SHAPE, seed=seed + c) * w for c, w in enumerate((2.0, 1.0, 0.5))], -1)


def glowing(**material) -> Volume:
    """Only an emission channel (a bolt's), transparent (eq. 12)."""
    return Volume({"emission": emission_grid()}, [-1, -0.8, -1.2], [1, 0.9, 1.1],
                  Material(emission=ChannelEmission(scale=1.5), blend="add", **material), name="glow")


def smoky_glow() -> Volume:
    """Emission and density together: what emits is dimmed by what absorbs around it."""
    return Volume({"density": smooth_density(SHAPE, seed=9), "emission": emission_grid(4)},
                  [-0.9, -1, -1], [1.1, 0.8, 0.9],
                  Material(sigma_t=3.0, albedo=0.7, emission=ChannelEmission(), phase={"type": "hg", "g": 0.3}),
                  rotation=[10, -20, 15], name="smoky")


CASES = {"emission channel alone": [glowing()], "emission channel in smoke": [smoky_glow()],
         "both": [glowing(), smoky_glow()]}
WAYS = {"rays": RenderSettings(composite="rays", pixels_per_voxel=0),
        "slices": RenderSettings(composite="slices", pixels_per_voxel=2),
        "raytrace": RenderSettings(method="raytrace")}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("way", WAYS)
def test_kernels_match_twins(renderer, case, way):
    vols = CASES[case]
    if way == "slices" and len(vols) > 1:
        pytest.skip("the slice compositor takes one volume")
    scene = Scene(CAM, vols, [SUN], background=[0.05, 0.1, 0.2])
    settings = WAYS[way]
    twin = ref.raytrace_reference if settings.method == "raytrace" else ref.zbuffer_reference
    expected = twin(pack_scene(scene), settings)
    assert expected[..., :3].max() > 0.2  # the emission shows
    close(renderer.render(scene, settings).rgba, expected)


def test_a_volume_without_density_glows(renderer):
    # no density channel: its occupancy comes from the emission channel alone, so nothing
    # that emits is skipped (a zero density would skip every brick)
    scene = Scene(CAM, [glowing()], [])
    for settings in WAYS.values():
        assert renderer.render(scene, settings).rgba[..., :3].max() > 0.2


def test_homogeneous_emission_channel_closed_form(renderer):
    # an eye ray through a homogeneous absorbing, emitting block of length d collects
    # j / sigma (1 - exp(-sigma d)), and transmittance exp(-sigma d) remains
    d, sigma, j = 2.0, 1.7, np.array([0.8, 0.4, 0.2])
    shape = (5, 6, 7)
    vol = Volume({"density": np.ones(shape, np.float32), "emission": np.broadcast_to(j, shape + (3,))},
                 [-1, -1, -1], [1, 1, 1], Material(sigma_t=sigma, albedo=0.0, emission=ChannelEmission()))
    cam = Camera([0, 0, -4], [0, 0, 0], fov_y=2, width=3, height=3)
    expected = j / sigma * (1 - np.exp(-sigma * d))
    for settings in WAYS.values():
        rgba = renderer.render(Scene(cam, [vol], []), settings).rgba
        np.testing.assert_allclose(rgba[1, 1, :3], expected, rtol=2e-3)
        np.testing.assert_allclose(rgba[1, 1, 3], 1 - np.exp(-sigma * d), rtol=2e-3)


def test_emission_types_and_errors():
    with pytest.raises(ValueError, match="emission channel"):
        Volume(smooth_density(SHAPE), [-1, -1, -1], [1, 1, 1], Material(emission=ChannelEmission()))
    with pytest.raises(ValueError, match="'emission.type'"):
        Material(emission={"type": "plasma"})
    with pytest.raises(ValueError, match="'emission.colour'"):
        Material(emission={"type": "channel", "colour": 1})
    assert Material(emission=[0, 0, 0]).emission.type == "none"
    assert Material(emission=2.0).emission.type == "constant"
    with pytest.raises(ValueError, match="unknown channel"):
        Volume({"smoke": smooth_density(SHAPE)}, [-1, -1, -1], [1, 1, 1])
    with pytest.raises(ValueError, match="different shapes"):
        Volume({"density": smooth_density(SHAPE), "emission": np.zeros((3, 3, 3, 3), np.float32)},
               [-1, -1, -1], [1, 1, 1])
