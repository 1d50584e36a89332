"""The physical sky (render/sky.py): Preetham's formulas against numbers worked by hand from
the paper, the sun against ASTM G-173 and the luminous solar constant, the sky's shape,
its ambient and ground against integrals of the model, the background of rendered frames
pixel by pixel, and config errors."""
import dataclasses

import numpy as np
import pytest

from skyfire.pipelines.config import ConfigError, load_config
from skyfire.render import AmbientLight, Camera, DirectionalLight, Material, RenderSettings, Scene, SkyLight, Volume
from skyfire.render.sky import UNIT, _spectra, air_mass, sky_Yxy, sun_transmittance, sun_xyz, zenith_Yxy

from .conftest import smooth_density
from .tolerances import (HAND_WORKED_RTOL, SKY_BACKGROUND_ATOL, SKY_BACKGROUND_RTOL, SOLAR_ILLUMINANCE_CONSTANT_RTOL,
                         SUN_VS_G173_ILLUMINANCE_RTOL, SUN_VS_G173_SPECTRUM_RTOL)


def toward(elevation, azimuth) -> np.ndarray:
    """Unit direction at elevation, azimuth degrees (the module's convention, +y up,
    azimuth from +z toward +x)."""
    e, a = np.radians(elevation), np.radians(azimuth)
    return np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])


def xyz(rgb) -> np.ndarray:
    """CIE XYZ of linear Rec.709 (colour-science's matrix the other way)."""
    import colour
    return np.asarray(rgb) @ np.asarray(colour.RGB_COLOURSPACES["ITU-R BT.709"].matrix_RGB_to_XYZ).T


def chromaticity(rgb) -> tuple:
    X, Y, Z = xyz(rgb)
    return Y, X / (X + Y + Z), Y / (X + Y + Z)


# -- Preetham's formulas, worked by hand ---------------------------------------------------
def test_zenith_worked_by_hand():
    # T = 3, theta_s = 60 degrees (pi / 3): chi = (4/9 - 3/120)(pi - 2 pi/3) = 0.4392412,
    # tan chi = 0.4698539, Y_z = (4.0453 * 3 - 4.9710) 0.4698539 - 0.2155 * 3 + 2.4192
    # = 5.139156 kcd/m^2; x_z = [9, 3, 1] . M_x . [theta^3, theta^2, theta, 1] = 0.2449286,
    # y_z = 0.2525731
    np.testing.assert_allclose(zenith_Yxy(3.0, np.pi / 3), [5.139156036248174, 0.24492859354203803,
                                                             0.2525731242208065], rtol=HAND_WORKED_RTOL)
    # T = 2, the sun at the zenith: chi = (4/9 - 2/120) pi, Y_z = 15.50067 kcd/m^2
    assert zenith_Yxy(2.0, 0.0)[0] == pytest.approx(15.500672137416844, rel=HAND_WORKED_RTOL)
    # the sky's own zenith is Y_z (F(0, theta_s) / F(0, theta_s)), in scene units, and its colour
    Y, x, y = chromaticity(SkyLight(30.0, 123.0, 3.0).radiance([0.0, 1.0, 0.0]))
    np.testing.assert_allclose([Y / (1e3 * UNIT), x, y], [5.139156036248174, 0.24492859354203803, 0.2525731242208065],
                               rtol=1e-9)


def test_perez_distribution_worked_by_hand():
    # T = 3, the sun at elevation 30 (toward +z), the view at elevation 30, 90 degrees
    # round (toward +x): cos gamma = 0.25, gamma = 1.3181161. Y: A..E = -0.9269, -0.6387,
    # 5.257, -2.2153, 0.1693; F(60 deg, gamma) = (1 - 0.9269 e^(-0.6387 / 0.5))
    # (1 + 5.257 e^(-2.2153 gamma) + 0.1693 / 16) = 0.9597288; F(0, 60 deg) = 0.7960636;
    # Y = 5.139156 * 0.9597288 / 0.7960636 = 6.195731; x and y the same way
    Yxy = sky_Yxy(3.0, toward(30, 0), toward(30, 90))
    np.testing.assert_allclose(Yxy, [6.195731449061474, 0.25465712676197866, 0.26748689936935455],
                               rtol=HAND_WORKED_RTOL)


def test_air_mass_kasten_young():
    # Kasten and Young 1989: 1 at the zenith, 1.994 at 60 degrees, 37.92 at the horizon
    np.testing.assert_allclose(air_mass([90.0, 30.0, 0.0]), [0.9997119918558381, 1.9942928525292494,
                                                            37.91960837783621], rtol=HAND_WORKED_RTOL)


# -- the sun ---------------------------------------------------------------------------------
def test_sun_at_air_mass_one_and_a_half_against_astm_g173():
    from colour.plotting.datasets.astm_g_173 import DATA_ASTMG173_DIRECT_CIRCUMSOLAR, DATA_ASTMG173_ETR

    def table(data, wl):
        return np.interp(wl, np.fromiter(data, float), np.fromiter(data.values(), float))
    # G-173: the sun 48.19 degrees from the zenith, aerosol optical depth 0.084 at 500 nm
    # = beta 0.5**-1.3 with Preetham's beta = 0.04608 T - 0.04586
    elevation, turbidity = 90.0 - 48.19, (0.084 / 0.5 ** -1.3 + 0.04586) / 0.04608
    wl = np.arange(400.0, 681.0, 10.0)
    direct = table(DATA_ASTMG173_ETR, wl) * sun_transmittance(wl, elevation, turbidity)
    np.testing.assert_allclose(direct, table(DATA_ASTMG173_DIRECT_CIRCUMSOLAR, wl), rtol=SUN_VS_G173_SPECTRUM_RTOL)
    observer, weights, _, _ = _spectra()
    g173 = table(DATA_ASTMG173_DIRECT_CIRCUMSOLAR, observer) @ weights
    assert sun_xyz(elevation, turbidity)[1] == pytest.approx(g173[1], rel=SUN_VS_G173_ILLUMINANCE_RTOL)


def test_solar_illuminance_constant():
    # outside the air: Darula, Kittler and Gueymard 2005, 133.8 klx
    _, weights, etr, _ = _spectra()
    assert 683.0 * (etr @ weights)[1] == pytest.approx(133.8e3, rel=SOLAR_ILLUMINANCE_CONSTANT_RTOL)


def test_sun_units_and_scale():
    sky = SkyLight(90.0, 0.0, 3.0)
    # the irradiance's luminance is the sun's illuminance in units of 10,000 lux
    lux = 683.0 * sun_xyz(90.0, 3.0)[1]
    assert xyz(sky.sun_irradiance)[1] == pytest.approx(lux * UNIT, rel=1e-9)
    # a clear noon sun near 100 klx (direct normal), about the example configs' 9
    assert 9.0 < xyz(sky.sun_irradiance)[1] < 11.0
    twice = SkyLight(90.0, 0.0, 3.0, scale=2.0)
    np.testing.assert_allclose(twice.sun_irradiance, 2 * sky.sun_irradiance, rtol=1e-12)
    np.testing.assert_allclose(twice.ambient, 2 * sky.ambient, rtol=1e-12)
    d = np.array([toward(20, 40), toward(-10, 0)])
    np.testing.assert_allclose(twice.radiance(d), 2 * sky.radiance(d), rtol=1e-12)


def test_sun_dims_and_reddens_toward_the_horizon():
    elevations = [90, 60, 30, 15, 8, 4, 2, 1]
    for turbidity in (2.0, 3.0, 6.0):
        suns = np.array([SkyLight(e, 0.0, turbidity).sun_irradiance for e in elevations])
        luminance = xyz(suns)[:, 1]
        assert np.all(np.diff(luminance) < 0)
        assert np.all(np.diff(suns[:, 0] / suns.sum(axis=1)) > 0)  # redder
        assert np.all(np.diff(suns[:, 2] / suns.sum(axis=1)) <= 0)  # less blue (none near the horizon)
        assert luminance[-1] < 0.02 * luminance[0]
    # haze dims it too
    assert xyz(SkyLight(30, 0, 6.0).sun_irradiance)[1] < xyz(SkyLight(30, 0, 2.0).sun_irradiance)[1]


# -- the sky ---------------------------------------------------------------------------------
def blueness(rgb) -> float:
    return rgb[2] / rgb.sum()


@pytest.mark.parametrize("elevation", [60.0, 30.0, 10.0])
def test_sky_is_bluer_overhead_and_brighter_near_the_sun(elevation):
    sky = SkyLight(elevation, 40.0, 3.0)
    zenith, horizon = sky.radiance(toward(90, 0)), sky.radiance(toward(2, 40 + 180))
    assert blueness(zenith) > blueness(horizon)
    near, away = sky.radiance(toward(elevation + 5, 40)), sky.radiance(toward(elevation + 5, 40 + 180))
    assert xyz(near)[1] > 2 * xyz(away)[1]


def uniform_directions(n, seed=0) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("elevation, turbidity, albedo", [(50.0, 3.0, 0.2), (5.0, 2.0, 0.0), (20.0, 8.0, 0.6)])
def test_ambient_is_the_mean_radiance_over_the_sphere(elevation, turbidity, albedo):
    # Monte Carlo over uniform directions: an integration independent of the model's own
    # quadrature, within four standard errors
    sky = SkyLight(elevation, 70.0, turbidity, albedo)
    L = sky.radiance(uniform_directions(400_000))
    mean, error = L.mean(axis=0), L.std(axis=0) / np.sqrt(len(L))
    assert np.all(np.abs(sky.ambient - mean) < 4 * error)
    assert np.all(error < 0.01 * mean)  # the test can tell a 4 % error


def test_ground_is_lambertian_under_the_sun_and_sky():
    sky = SkyLight(35.0, 10.0, 3.0, ground_albedo=0.3)
    d = uniform_directions(400_000, seed=1)
    up = d[d[:, 1] > 0]
    # irradiance on the ground: the sun's on a tilted surface and the sky's, cosine weighted
    # (uniform over the hemisphere: E = 2 pi mean(L cos))
    sky_irradiance = 2 * np.pi * (sky.radiance(up) * up[:, 1:2]).mean(axis=0)
    expected = 0.3 / np.pi * (sky.sun_irradiance * np.sin(np.radians(35.0)) + sky_irradiance)
    np.testing.assert_allclose(sky.radiance([[0.3, -0.5, 0.1], [0.0, -1.0, 0.0]]), [expected] * 2, rtol=0.01)
    assert np.all(sky.radiance([0.0, -1.0, 0.0]) == sky.radiance([0.6, -0.01, 0.8]))  # uniform


def test_a_scene_takes_the_sun_and_the_ambient_from_its_sky():
    sky = SkyLight(25.0, 200.0, 3.0)
    cam = Camera([0, 0, -5], [0, 0, 0])
    scene = Scene(cam, [], [sky, AmbientLight([0.1, 0.0, 0.0])])
    (sun,) = scene.direct_lights
    assert isinstance(sun, DirectionalLight)
    np.testing.assert_allclose(sun.direction, -toward(25.0, 200.0), atol=1e-12)  # it travels away from the sun
    np.testing.assert_allclose(sun.irradiance, sky.sun_irradiance)
    np.testing.assert_allclose(scene.ambient, sky.ambient + [0.1, 0.0, 0.0])
    assert scene.sky is sky
    with pytest.raises(ValueError, match="'background' is the sky's"):
        Scene(cam, [], [sky], background=[0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="at most one sky light, got 2"):
        Scene(cam, [], [sky, SkyLight()])


@pytest.mark.parametrize("kw, key", [(dict(sun_elevation=-1.0), "sun_elevation"), (dict(sun_elevation=91.0),
                                     "sun_elevation"), (dict(turbidity=1.9), "turbidity"),
                                     (dict(ground_albedo=1.5), "ground_albedo"), (dict(scale=-1.0), "scale"),
                                     (dict(sun_azimuth=float("nan")), "sun_azimuth")])
def test_bad_values_name_the_key(kw, key):
    with pytest.raises(ValueError, match=f"'{key}' must be"):
        SkyLight(**kw)


# -- frames ----------------------------------------------------------------------------------
CAM = Camera([0.3, 0.4, -4.0], [0, 0.1, 0], fov_y=50, width=23, height=19)
WAYS = {"rays": RenderSettings(composite="rays", pixels_per_voxel=0),
        "rays, warped": RenderSettings(composite="rays", pixels_per_voxel=0.5),
        "slices": RenderSettings(composite="slices", pixels_per_voxel=2),
        "slices, warped": RenderSettings(composite="slices", pixels_per_voxel=0.5),
        "raytrace": RenderSettings(method="raytrace")}


def cloud() -> Volume:
    return Volume(smooth_density((13, 11, 15), seed=3), [-1, -0.8, -1], [1, 0.8, 1.2],
                  Material(sigma_t=4.0, albedo=0.9, phase={"type": "hg", "g": 0.5}))


def background(camera, sky, px=None, py=None) -> np.ndarray:
    """The sky along each pixel's eye ray, float64, through Camera.rays."""
    if px is None:
        py, px = np.mgrid[0:camera.height, 0:camera.width] + 0.5
    _, d = camera.rays(px, py)
    return sky.radiance(d)


@pytest.mark.parametrize("way", list(WAYS))
def test_frames_show_the_sky_behind_the_volumes_times_their_transmittance(renderer, way):
    sky = SkyLight(12.0, 150.0, 3.0)
    settings = WAYS[way]
    frame = renderer.render(Scene(CAM, [cloud()], [sky]), settings, aovs=True)
    # the same light as plain lights, over black: what the volumes themselves give
    plain = renderer.render(Scene(CAM, [cloud()], [sky.sun_light(), AmbientLight(sky.ambient)]), settings)
    T = 1.0 - plain.rgba[..., 3:]
    assert T.min() < 0.1 and T.max() == 1.0  # the cloud both hides and shows the sky
    sky_rgb = background(CAM, sky)
    np.testing.assert_allclose(frame.rgba[..., :3], plain.rgba[..., :3] + T * sky_rgb,
                               rtol=SKY_BACKGROUND_RTOL, atol=SKY_BACKGROUND_ATOL)
    np.testing.assert_array_equal(frame.rgba[..., 3], plain.rgba[..., 3])
    # the layers: beauty = scatter + emission + the sky times transmittance, pixel by pixel
    a = frame.aovs
    np.testing.assert_allclose(frame.rgba[..., :3], a["scatter"] + a["emission"] + sky_rgb * a["transmittance"],
                               rtol=SKY_BACKGROUND_RTOL, atol=1e-5)


def test_raytrace_pixel_subsets_and_an_empty_view_show_the_sky(renderer):
    sky = SkyLight(40.0, 30.0, 4.0)
    px = np.array([[0.5, 0.5], [11.2, 9.7], [22.5, 18.5], [3.3, 14.1]], np.float32)
    frame = renderer.render(Scene(CAM, [cloud()], [sky]), RenderSettings(method="raytrace"), pixels=px)
    plain = renderer.render(Scene(CAM, [cloud()], [sky.sun_light(), AmbientLight(sky.ambient)]),
                            RenderSettings(method="raytrace"), pixels=px)
    expected = plain.rgba[:, :3] + (1 - plain.rgba[:, 3:]) * background(CAM, sky, px[:, 0], px[:, 1])
    np.testing.assert_allclose(frame.rgba[:, :3], expected, rtol=SKY_BACKGROUND_RTOL, atol=SKY_BACKGROUND_ATOL)
    # no volume: the image is the sky itself, alpha 0; looking down, the ground
    down = Camera([0, 2, 0], [0.2, 0, 0.1], fov_y=40, width=9, height=7)
    for cam in (CAM, down):
        empty = renderer.render(Scene(cam, [], [sky]))
        np.testing.assert_allclose(empty.rgba[..., :3], background(cam, sky), rtol=SKY_BACKGROUND_RTOL)
        assert np.all(empty.rgba[..., 3] == 0)
    np.testing.assert_allclose(empty.rgba[..., :3], np.broadcast_to(sky.ground_radiance, (7, 9, 3)), rtol=1e-6)


def test_each_frame_shows_its_own_sky_and_view(renderer):
    sky = SkyLight(30.0, 0.0, 3.0)
    a = renderer.render(Scene(CAM, [], [sky])).rgba.copy()
    b = renderer.render(Scene(CAM, [], [dataclasses.replace(sky, sun_azimuth=90.0)])).rgba.copy()
    turned = dataclasses.replace(CAM, look_at=np.array([1.0, 0.5, 0.0]))
    c = renderer.render(Scene(turned, [], [sky])).rgba
    assert np.abs(a - b).max() > 0.01 and np.abs(a - c).max() > 0.01
    np.testing.assert_allclose(c[..., :3], background(turned, sky), rtol=SKY_BACKGROUND_RTOL)


# -- config ----------------------------------------------------------------------------------
SKY_CONFIG = """
[camera]
position = [0, 0, -5]
look_at = [0, 0, 0]
width = 16
height = 12
{render}
[[lights]]
type = "sky"
{sky}
"""


def write(tmp_path, sky="", render="", more=""):
    path = tmp_path / "sky.toml"
    path.write_text(SKY_CONFIG.format(sky=sky, render=render) + more)
    return path


def test_config_sky_and_its_keyframes(tmp_path):
    path = write(tmp_path, 'sun_elevation = { keys = [[1, 20.0], [3, 2.0]] }\nsun_azimuth = 45\nturbidity = 2.5',
                 more='[animation]\nframes = "1-3"\n')
    config = load_config(path)
    skies = [config.scene(f)[0].sky for f in (1, 2, 3)]
    assert [s.sun_elevation for s in skies] == [20.0, 11.0, 2.0]
    assert skies[0].sun_azimuth == 45 and skies[0].turbidity == 2.5


@pytest.mark.parametrize("sky, render, more, message", [
    ("sun_elevation = -3", "", "", r"\[\[lights\]\] #1 'sun_elevation': must be in \[0, 90\], got -3"),
    ("turbidity = 12", "", "", r"\[\[lights\]\] #1 'turbidity': must be in \[2, 10\]"),
    ("elevation = 10", "", "", r"\[\[lights\]\] #1 'elevation': unknown key \(did you mean 'sun_elevation'\?\)"),
    ("sun_azimuth = [1, 2, 3]", "", "", r"\[\[lights\]\] #1 'sun_azimuth': must be a finite number"),
    ("", "[render]\nbackground = [0.1, 0.2, 0.3]", "", r"\[render\] 'background': is the sky's"),
    ("", "", '[[lights]]\ntype = "sky"\n', r"\[\[lights\]\] #2 'type': a second sky light"),
])
def test_config_errors_name_the_key(tmp_path, sky, render, more, message):
    with pytest.raises(ConfigError, match=r"sky\.toml: " + message):
        load_config(write(tmp_path, sky, render, more))


def test_sunset_config_renders_the_sky(renderer):
    from pathlib import Path
    config = load_config(Path(__file__).parent.parent / "configs" / "cumulus_sunset.toml")
    scene, settings = config.scene(1)
    assert scene.sky is not None and scene.sky.sun_elevation < 10 and not np.any(scene.background)
    # a small view of its sky alone: every pixel the sky, the sun's light orange
    small = dataclasses.replace(scene.camera, width=12, height=10)
    frame = renderer.render(Scene(small, [], scene.lights), settings)
    np.testing.assert_allclose(frame.rgba[..., :3], background(small, scene.sky), rtol=SKY_BACKGROUND_RTOL)
    r, g, b = scene.sky.sun_irradiance
    assert r > 1.5 * g > 2 * b
