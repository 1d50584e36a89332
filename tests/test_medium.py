"""One medium model (kernels/medium.h, render/medium.py): channels and emission types,
every kernel against its twin on odd sizes, and closed forms."""
import numpy as np
import pytest

from skyfire.render import (BlackbodyEmission, ChannelEmission, Camera, DirectionalLight, Material, RenderSettings,
                            Scene, Volume)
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


def pairs(cases: dict) -> list:
    """(case, way) of every compositor that takes the case (slices: one volume)."""
    return [(case, way) for case in cases for way in WAYS
            if way != "slices" or len(cases[case]() if callable(cases[case]) else cases[case]) == 1]


@pytest.mark.parametrize("case, way", pairs(CASES))
def test_kernels_match_twins(renderer, case, way):
    vols = CASES[case]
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


# ---------------------------------------------------------------- fire: temperature through a colour table


def fire(mode="physical", **kw) -> Volume:
    """Soot and a hot core of 700-2400 K, hydrocarbon fuel (glows from 800 K), rotated."""
    from skyfire.phenomena import fuel
    soot = smooth_density(SHAPE, seed=11)
    temperature = 700.0 + 1700.0 * smooth_density(SHAPE, seed=12) / smooth_density(SHAPE, seed=12).max()
    # physical: intensity about 1 / Y(2000 K) brings the hottest gas near radiance 1
    intensity = 1.5e-3 if mode == "physical" else 0.8
    mat = dict(sigma_t=2.5, albedo=0.3, phase={"type": "hg", "g": 0.2},
               emission=BlackbodyEmission(mode=mode, intensity=intensity, fuel=fuel("hydrocarbon")))
    mat.update(kw)
    return Volume({"density": soot, "temperature": temperature.astype(np.float32)}, [-1, -0.9, -1.1],
                  [0.9, 1.0, 1.2], Material(**mat), rotation=[-10, 25, 5], name="fire")


FIRES = {"physical": lambda: [fire()], "chromaticity": lambda: [fire("chromaticity")],
         "fire in a glow": lambda: [fire(), glowing()]}


@pytest.mark.parametrize("case, way", pairs(FIRES))
def test_fire_kernels_match_twins(renderer, case, way):
    vols = FIRES[case]()
    scene = Scene(CAM, vols, [SUN], background=[0.05, 0.1, 0.2])
    settings = WAYS[way]
    twin = ref.raytrace_reference if settings.method == "raytrace" else ref.zbuffer_reference
    expected = twin(pack_scene(scene), settings)
    assert expected[..., 0].max() > 0.3  # the fire glows
    close(renderer.render(scene, settings).rgba, expected)


def hot_block(temperature, density=1.0, size=2.0, mode="physical", intensity=1e-3, at=0.0) -> Volume:
    shape = (4, 5, 6)
    return Volume({"density": np.full(shape, density, np.float32), "temperature": np.full(shape, temperature, np.float32)},
                  [-1, -1, at - size / 2], [1, 1, at + size / 2],
                  Material(sigma_t=1.3, albedo=0.4, emission=BlackbodyEmission(mode=mode, intensity=intensity)))


def colour_of(temperature, mode="physical") -> np.ndarray:
    from skyfire.render.blackbody import blackbody_table
    return blackbody_table(mode).sample(temperature)


CENTRE = Camera([0, 0, -6], [0, 0, 0], fov_y=2, width=3, height=3)


def test_hot_soot_block_closed_form(renderer):
    # Kirchhoff: j = sigma_t (1 - albedo) density B(T) intensity, so a homogeneous block of
    # length d shows (1 - albedo) B(T) intensity (1 - exp(-sigma_t d)), and no light
    vol = hot_block(1800.0)
    expected = 0.6 * colour_of(1800.0) * 1e-3 * (1 - np.exp(-1.3 * 2.0))
    for settings in WAYS.values():
        np.testing.assert_allclose(renderer.render(Scene(CENTRE, [vol], []), settings).rgba[1, 1, :3], expected,
                                   rtol=2e-3)


def test_a_grid_emits_its_voxels_emission_interpolated(renderer):
    # halfway between a voxel at 1500 K and one at 2100 K the medium emits the mean of
    # their black bodies, not the black body of their mean temperature (3x less here): the
    # table is steep, and taken at temperatures interpolated between voxels it put the
    # bench's fireball 11 % off raytrace of its particles, against 3.9 % (docs/explosion.md)
    shape = (4, 3, 2)
    temperature = np.empty(shape, np.float32)
    temperature[..., 0], temperature[..., 1] = 1500.0, 2100.0
    vol = Volume({"density": np.ones(shape, np.float32), "temperature": temperature}, [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=1.3, albedo=0.4, emission=BlackbodyEmission(intensity=1e-3)))
    mean = 0.5 * (colour_of(1500.0) + colour_of(2100.0))
    expected = 0.6 * mean * 1e-3 * (1 - np.exp(-1.3 * 2.0))  # the centre pixel's ray: x = 0, halfway
    for settings in WAYS.values():
        np.testing.assert_allclose(renderer.render(Scene(CENTRE, [vol], []), settings).rgba[1, 1, :3], expected,
                                   rtol=2e-3)


def test_hot_block_behind_a_soot_slab_closed_form(renderer):
    # what emits behind soot is dimmed by the soot in front: exp(-sigma_t d) of the slab
    hot = hot_block(2000.0, at=1.0)
    slab = Volume(np.full((3, 3, 3), 0.8, np.float32), [-1, -1, -1.0], [1, 1, -0.5],
                  Material(sigma_t=2.0, albedo=0.0))
    alone = 0.6 * colour_of(2000.0) * 1e-3 * (1 - np.exp(-1.3 * 2.0))
    for settings in (WAYS["rays"], WAYS["raytrace"]):
        got = renderer.render(Scene(CENTRE, [hot, slab], []), settings).rgba[1, 1, :3]
        np.testing.assert_allclose(got, alone * np.exp(-2.0 * 0.8 * 0.5), rtol=2e-3)


def test_chromaticity_emits_without_soot_and_nothing_below_ignition(renderer):
    from skyfire.phenomena import fuel
    # no soot at all: the hot gas still glows, at intensity * colour(T) per unit length
    # (its occupancy comes from the temperature channel)
    vol = hot_block(1500.0, density=0.0, mode="chromaticity", intensity=0.3)
    expected = 0.3 * colour_of(1500.0, "chromaticity") * 2.0
    for settings in WAYS.values():
        np.testing.assert_allclose(renderer.render(Scene(CENTRE, [vol], []), settings).rgba[1, 1, :3], expected,
                                   rtol=2e-3)
    # the hydrocarbon fuel ignites at 800 K: 780 K is black, 820 K glows
    for temperature, glows in ((780.0, False), (820.0, True)):
        cold = hot_block(temperature, density=0.0, mode="chromaticity")
        cold.material.emission = BlackbodyEmission(mode="chromaticity", intensity=1.0, fuel=fuel("hydrocarbon"))
        rgb = renderer.render(Scene(CENTRE, [cold], []), WAYS["raytrace"]).rgba[1, 1, :3]
        assert (rgb.max() > 1e-3) == glows


def test_fireball_particles_match_twins(renderer):
    # metaballs carrying kelvin: raytrace samples the particles' temperature itself
    # (kernels/raytrace.cl, particle_sum8), zbuffer the splatted channels
    from .test_splat import balls, mixed_particles
    p = mixed_particles(60, seed=3)
    p[:, 4] *= 0.5
    kelvin = np.random.default_rng(5).uniform(900.0, 2400.0, len(p)).astype(np.float32)
    vol = Volume(balls(p, 0.3, temperature=kelvin),
                 material=Material(sigma_t=2.0, albedo=0.3, emission=BlackbodyEmission(intensity=1e-2)))
    scene = Scene(CAM, [vol], [SUN], background=[0.05, 0.1, 0.2])
    for settings in (RenderSettings(method="raytrace"), RenderSettings(method="raytrace", raytrace_density="grid"),
                     WAYS["rays"]):
        twin = ref.raytrace_reference if settings.method == "raytrace" else ref.zbuffer_reference
        expected = twin(pack_scene(scene), settings)
        assert expected[..., 0].max() > 0.2
        close(renderer.render(scene, settings).rgba, expected)
