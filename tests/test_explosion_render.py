"""Explosions through the config layer and the renderer: the volume type and its default
material, fuels resolved by the config, simulation grids of temperature end to end, the
paper's method against the reference."""
import copy
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from skyfire.phenomena import Explosion, fuel
from skyfire.pipelines.cli import main
from skyfire.pipelines.config import load_config
from skyfire.pipelines.volume_types import EXPLOSION_ALBEDO, EXPLOSION_EXPOSURE_FRACTION, EXPLOSION_SIGMA_T_RADIUS
from skyfire.render import Attenuation, BlackbodyEmission, RenderSettings
from skyfire.render.blackbody import blackbody_table, blackbody_xyz
from skyfire.render.metrics import relative_rms as rrms

from .test_config import config_error, toml_dumps
from .tolerances import EXPLOSION_ZBUFFER_VS_RAYTRACE_RRMS, RAYTRACE_CONVERGED_RRMS

SKY = [0.32, 0.38, 0.48]
SUN = {"type": "directional", "direction": [0.5, -0.8, 0.4], "irradiance": [4.0, 3.8, 3.5]}
AMBIENT = {"type": "ambient", "radiance": [0.3, 0.32, 0.38]}
# a small explosion: 400 particles, two noise octaves (its finest lattice a few voxels)
SMALL = {"type": "explosion", "count": 400, "seed": 3, "noise_octaves": 2, "turbulence": 0.35, "resolution": 48}
FLAME_CSV = "temperature, r, g, b, soot_yield\n800, 0, 0, 0, 1\n1500, 0.5, 0.7, 1.0, 0.5\n2500, 0.5, 0.7, 1.0, 0.1\n"


def write(tmp_path, volume: dict, name="boom.toml", **tables) -> Path:
    """A config of one volume under a sun and a sky, 48x40 pixels."""
    data = {"camera": {"position": [0.0, 0.3, -6.5], "look_at": [0.0, 0.15, 0.0], "fov_y": 35.0, "width": 48,
                       "height": 40},
            "render": {"background": SKY}, "lights": [SUN, AMBIENT], "volumes": [volume], **tables}
    path = tmp_path / name
    path.write_text(toml_dumps(data))
    return path


def test_every_explosion_key_reaches_the_generator(tmp_path):
    keys = dict(count=300, seed=7, centre=[0.5, -0.2, 1.0], radius=1.5, duration=2.0, fuel="methane", soot=0.8,
                core_temperature=2500.0, ambient_temperature=290.0, expansion_time=0.2, rise_speed=1.1,
                turbulence=0.3, roll=2.0, noise_amplitude=0.4, noise_octaves=2, noise_size=32)
    assert set(keys) | {"fuel_file"} == set(Explosion.keys())  # fuel_file: test_custom_fuels_...
    path = write(tmp_path, {"type": "explosion", **keys, "time_offset": 0.25, "resolution": [40, 32, 36]},
                 animation={"frames": "1-3", "fps": 10.0})
    vol = load_config(path).scene(3)[0].volumes[0]  # 0.2 s after the first frame
    want = Explosion(**keys).metaballs(0.45, [40, 32, 36])
    balls = vol.provider
    np.testing.assert_array_equal(balls.particles[:, :3], want.centres)
    np.testing.assert_array_equal(balls.particles[:, 3], want.radius)
    np.testing.assert_array_equal(balls.particles[:, 4], want.channels["density"])
    np.testing.assert_array_equal(balls.temperature, want.channels["temperature"])
    np.testing.assert_array_equal(balls.noise_to_tile, want.noise_to_tile)
    np.testing.assert_array_equal(vol.bbox_min, want.bbox_min)
    np.testing.assert_array_equal(vol.bbox_max, want.bbox_max)
    assert vol.shape == (36, 32, 40)


def test_default_material_is_the_explosions_own_fire(tmp_path):
    vol = load_config(write(tmp_path, {**SMALL, "radius": 1.5, "fuel": "methane", "core_temperature": 2600.0,
                                       "time_offset": 0.3})).scene(1)[0].volumes[0]
    m = vol.material
    assert m.sigma_t == EXPLOSION_SIGMA_T_RADIUS / 1.5
    np.testing.assert_array_equal(m.albedo, [EXPLOSION_ALBEDO] * 3)
    e = m.emission
    assert isinstance(e, BlackbodyEmission) and e.mode == "physical" and e.fuel.name == "methane"
    assert e.intensity == 1.0 / blackbody_xyz(EXPLOSION_EXPOSURE_FRACTION * 2600.0)[1]
    # the table's own keys win; a blackbody table without a fuel takes the explosion's,
    # and a chromaticity one keeps its own intensity (1)
    over = {**SMALL, "time_offset": 0.3, "sigma_t": 3.0, "albedo": 0.4,
            "emission": {"type": "blackbody", "mode": "chromaticity", "colour_space": "acescg"}}
    m = load_config(write(tmp_path, over)).scene(1)[0].volumes[0].material
    assert (m.sigma_t, m.emission.mode, m.emission.colour_space, m.emission.intensity) == \
        (3.0, "chromaticity", "acescg", 1.0)
    np.testing.assert_array_equal(m.albedo, [0.4] * 3)
    assert m.emission.fuel.name == "hydrocarbon"  # the explosion's default fuel
    m = load_config(write(tmp_path, {**over, "emission": {"type": "blackbody", "fuel": "methane"}})).scene(1)[0]\
        .volumes[0].material
    assert m.emission.fuel.name == "methane"
    assert m.emission.intensity == 1.0 / blackbody_xyz(EXPLOSION_EXPOSURE_FRACTION * 2400.0)[1]


def grid_volume(**emission) -> dict:
    return {"type": "grid", "file": "sim.npz", "key": "soot", "temperature": "sim.npz", "temperature_key": "kelvin",
            "bbox_min": [-1.0, -1.0, -1.0], "bbox_max": [1.0, 1.0, 1.0], "sigma_t": 1.3, "albedo": 0.4,
            "emission": {"type": "blackbody", "intensity": 1e-3, **emission}}


def simulation(folder, density=0.8, temperature=1900.0, shape=(6, 5, 7)):
    """sim.npz (arrays "soot" and "kelvin", what a fluid solver writes) and flame.csv."""
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / "sim.npz", soot=np.full(shape, density), kelvin=np.full(shape, temperature))
    (folder / "flame.csv").write_text(FLAME_CSV)


@pytest.mark.parametrize("volume, message", [
    (grid_volume(fuel="wood"), "'emission.fuel': must be one of ['custom', 'hydrocarbon', 'methane'], got 'wood'"),
    (grid_volume(fuel=3), "'emission.fuel': must be a fuel name"),
    (grid_volume(fuel="custom"), "'emission.fuel_file': missing: fuel \"custom\" reads its table from a CSV file"),
    (grid_volume(fuel_file="flame.csv"), "'emission.fuel_file': is the CSV of fuel = \"custom\", and 'emission.fuel' "
                                         "is missing"),
    (grid_volume(fuel="hydrocarbon", fuel_file="flame.csv"), "'emission.fuel_file': is the CSV of fuel = \"custom\", "
                                                             "not of fuel 'hydrocarbon'"),
    (grid_volume(fuel="custom", fuel_file="nothere.csv"), "'emission.fuel_file': no such file: "),
    (grid_volume(fuel="custom", fuel_file="bad.csv"), "'emission.fuel_file': fuel file {folder}/bad.csv line 3: "
                                                      "temperatures must increase, 1400 follows 1500"),
    ({**SMALL, "fuel": "wood"}, "'fuel': must be one of ['custom', 'hydrocarbon', 'methane'], got 'wood'"),
    ({**SMALL, "fuel": "custom"}, "'fuel_file': is given exactly when fuel = 'custom'"),
    ({**SMALL, "fuel": "custom", "fuel_file": "bad.csv"}, "'fuel_file': fuel file {folder}/bad.csv line 3: "),
    ({**SMALL, "fuel_file": "nothere.csv"}, "'fuel_file': no such file: "),
    ({**SMALL, "bbox_min": [0.0, 0.0, 0.0]}, "'bbox_min': volumes of type 'explosion' place their own box"),
    ({**SMALL, "time_offset": -1.0}, "'time_offset': puts the frame at -1 s, before the detonation"),
])
def test_fuel_and_box_errors_name_the_key(tmp_path, volume, message):
    simulation(tmp_path)
    (tmp_path / "bad.csv").write_text("800, 0, 0, 0, 1\n1500, 1, 1, 1, 0.5\n1400, 1, 1, 1, 0.5\n")
    path = write(tmp_path, volume)
    error = config_error(path)
    assert error.startswith(f"{path}: [[volumes]] #1 ") and message.format(folder=tmp_path) in error, error


def test_custom_fuels_resolve_against_the_config_and_are_hashed(tmp_path):
    simulation(tmp_path / "shot")
    path = write(tmp_path / "shot", grid_volume(fuel="custom", fuel_file="flame.csv"))
    config = load_config(path)
    e = config.scene(1)[0].volumes[0].material.emission
    np.testing.assert_array_equal(e.fuel.multiplier, fuel("custom", tmp_path / "shot" / "flame.csv").multiplier)
    explosion = load_config(write(tmp_path / "shot", {**SMALL, "fuel": "custom", "fuel_file": "flame.csv",
                                                      "time_offset": 0.3}, name="boom2.toml"))
    vol = explosion.scene(1)[0].volumes[0]
    assert vol.material.emission.fuel.ignition == 800.0 and vol.material.emission.fuel.name.endswith("flame.csv")
    # the fuel's table is an input of the frames: another table, another hash
    before = config.hash()
    (tmp_path / "shot" / "flame.csv").write_text(FLAME_CSV.replace("0.7", "0.6"))
    assert load_config(path).hash() != before


def test_simulation_grids_render_end_to_end(tmp_path, capsys):
    # a fluid solver's soot and temperature grids (an npz), a custom fuel, through `skyfire
    # render` to the EXR: a homogeneous hot block shows (1 - albedo) B(T) intensity times
    # the fuel's multiplier times (1 - exp(-sigma_t rho d)), Kirchhoff's law in closed form
    simulation(tmp_path)
    data = {"camera": {"position": [0.0, 0.0, -6.0], "look_at": [0.0, 0.0, 0.0], "fov_y": 2.0, "width": 3, "height": 3},
            "output": {"path": "out/sim.####.exr", "dtype": "float"},
            "volumes": [grid_volume(fuel="custom", fuel_file="flame.csv")]}
    path = tmp_path / "sim.toml"
    path.write_text(toml_dumps(data))
    assert main(["render", str(path), "--quiet"]) == 0
    capsys.readouterr()
    rgba = oiio.ImageInput.open(str(tmp_path / "out" / "sim.0001.exr")).read_image("float")
    expected = (0.6 * blackbody_table("physical").sample(1900.0) * [0.5, 0.7, 1.0] * 1e-3
                * (1 - np.exp(-1.3 * 0.8 * 2.0)))
    np.testing.assert_allclose(rgba[1, 1, :3], expected, rtol=2e-3)
    np.testing.assert_allclose(rgba[1, 1, 3], 1 - np.exp(-1.3 * 0.8 * 2.0), rtol=2e-3)


def test_explosion_config_renders_end_to_end(tmp_path, capsys):
    # two frames of a detonation, 0.3 s and 0.9 s after it, through `skyfire render` to
    # EXRs and PNG previews: hot and then sooty, as a person sees an explosion
    path = write(tmp_path, {**SMALL, "time_offset": 0.3}, output={"path": "out/boom.####.exr", "png": True},
                 animation={"frames": "1-2", "fps": 1.0 / 0.6})
    assert main(["render", str(path), "--quiet"]) == 0
    capsys.readouterr()
    hot, sooty = (oiio.ImageInput.open(str(tmp_path / "out" / f"boom.000{f}.png")).read_image("uint8").astype(int)
                  for f in (1, 2))
    sky = np.round(255 * ((1.055 * np.array(SKY) ** (1 / 2.4)) - 0.055)).astype(int)

    def luminance(rgb):
        return rgb @ [0.2126, 0.7152, 0.0722]

    # a bright yellow-white core: the brightest pixel is red and green at full scale, blue well up
    r, g, b = hot.reshape(-1, 3)[np.argmax(luminance(hot.reshape(-1, 3)))]
    assert r == 255 and g >= 230 and b >= 100, (r, g, b)
    # cooler, orange-red edges: glowing pixels (redder than the sky by far) whose green is
    # well below their red
    glow = hot.reshape(-1, 3)[(hot[..., 0] > 200).ravel()]
    assert np.mean(glow[:, 1] < 0.75 * glow[:, 0]) > 0.2
    # dark soot later: many pixels far darker than the sky
    dark = luminance(sooty.reshape(-1, 3)) < 0.6 * luminance(sky)
    assert dark.mean() > 0.15, dark.mean()
    assert (tmp_path / "out" / "boom.0002.exr").is_file()


def test_zbuffer_matches_converged_raytrace_on_a_small_explosion(renderer, tmp_path):
    # fire and soot together (0.7 s: the emission 45 % of the light, soot lit and shadowed
    # by the sun), the explosion's default material, default render settings
    path = write(tmp_path, {**SMALL, "time_offset": 0.7, "resolution": 80})
    scene, settings = load_config(path).scene(1)
    assert settings == RenderSettings()
    fine = renderer.render(scene, RenderSettings(method="raytrace", raytrace_density="grid", step=0.25,
                                                 shadow_step=0.25)).rgba
    finer = renderer.render(scene, RenderSettings(method="raytrace", raytrace_density="grid", step=0.125,
                                                  shadow_step=0.125)).rgba
    assert rrms(fine, finer) < RAYTRACE_CONVERGED_RRMS
    zb = renderer.render(scene, settings).rgba
    error = rrms(zb, finer)
    assert error < EXPLOSION_ZBUFFER_VS_RAYTRACE_RRMS
    # and against the particles themselves (the texture build's error too)
    exact = renderer.render(scene, RenderSettings(method="raytrace", step=0.25, shadow_step=0.25)).rgba
    assert rrms(zb, exact) < EXPLOSION_ZBUFFER_VS_RAYTRACE_RRMS
    # both parts matter: without its emission, or without the soot's shadows, the image is
    # several times further off than the method (measured 18 % and 4.5 %, against 1.05 %, before
    # the emission was taken at the voxels; the method 0.83 % since)
    cold, unshadowed = copy.deepcopy(scene), copy.deepcopy(scene)
    cold.volumes[0].material.emission = BlackbodyEmission(intensity=0.0)
    unshadowed.volumes[0].material.attenuation = Attenuation(scale=0.0)
    errors = [rrms(renderer.render(s, settings).rgba, finer) for s in (cold, unshadowed)]
    assert min(errors) > 3 * error, (errors, error)
