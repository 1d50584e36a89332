"""Multiple scattering by octaves (render/multiscatter.py, kernels/shade.h): single scattering
bit for bit at one octave, closed forms, the energy bound, monotony in a, every kernel against
its twin; and (marked, needs Mitsuba 3) the fitted octaves against full multiple scattering."""
from pathlib import Path

import numpy as np
import pytest

from skyfire.render import (Attenuation, Camera, DirectionalLight, Material, MultipleScattering, Phase, PointLight,
                            RenderSettings, Scene, Volume)
from skyfire.render import reference as ref
from skyfire.render.gpu_scene import pack_scene
from skyfire.render.metrics import relative_rms as rrms
from skyfire.render.multiscatter import (FITTED_A, FITTED_B, FITTED_C, FITTED_D, FITTED_OCTAVES, MAX_OCTAVES,
                                         OCTAVE_ROW, SUM_TABLE, tabulated_sum)

from .conftest import smooth_density
from .test_analytic import SETTINGS, centre, slab_scene
from .test_kernels import CAM, CASES, MIX, SUN, close, cloud
from .tolerances import ALPHA_ROUNDING_ATOL, KERNEL_VS_REFERENCE_RTOL, OCTAVE_SUM_TABLE_RTOL, SLAB_SINGLE_SCATTER_RTOL

# d: the buildup weighs the octaves beyond the first by 1 - exp(-sigma_t rho d), 0.63 in
# test_analytic's slab (sigma_t 4)
OCTAVES = MultipleScattering(octaves=4, a=0.6, b=0.7, c=0.4, d=0.25)

# every way a frame is shaded: per voxel (rays and slices compositors), per eye ray in the
# slice compositor, raytrace's shadow rays
WAYS = {"voxel-rays": dict(pixels_per_voxel=0), "voxel-slices": dict(shading="voxel"), "ray-slices": dict(shading="ray"),
        "raytrace": dict(method="raytrace")}
SHADED = {"voxel-rays": "voxel", "voxel-slices": "voxel", "ray-slices": "ray"}  # the Frame's metadata, per way


def ways_scene(**material):
    """One cloud under one sun, seen from outside: every way of WAYS applies to it."""
    return Scene(CAM, [cloud(**material)], [SUN], background=[0.05, 0.1, 0.2])


@pytest.mark.parametrize("way", WAYS)
@pytest.mark.parametrize("phase", ["hg", "mix"])
def test_one_octave_is_single_scattering_bit_for_bit(renderer, way, phase):
    # one octave whatever a, b, c (and a = 0 whatever the octaves) is the default, single
    # scattering, to the bit; one octave more is not
    scene = ways_scene(**({"phase": MIX} if phase == "mix" else {}))
    f = renderer.render(scene, RenderSettings(**WAYS[way]))
    assert f.metadata.get("shading") == SHADED.get(way)
    single = f.rgba
    for ms in (MultipleScattering(1, 0.9, 0.1, 0.2), MultipleScattering(5, 0.0, 0.3, 0.7)):
        np.testing.assert_array_equal(renderer.render(scene, RenderSettings(**WAYS[way], multiple_scattering=ms)).rgba,
                                      single)
    two = renderer.render(scene, RenderSettings(**WAYS[way], multiple_scattering=MultipleScattering(2, 0.9, 0.1, 0.2)))
    cloud_px = single[..., 3] > 0.01
    assert np.all(two.rgba[cloud_px, :3] > single[cloud_px, :3])


@pytest.mark.parametrize("case", ["several-lights", "point-inside", "mixed-phase", "surface-curve-lobes",
                                  "sparse-bricks-two-lights", "three-overlapping-curves"])
@pytest.mark.parametrize("method", ["zbuffer", "raytrace"])
def test_one_octave_is_single_scattering_in_every_kernel(renderer, case, method):
    # the sweep's other shading kernels (first and later lights, lamps, mixes, surface
    # terms, brick by brick, groups) and raytrace with lamps
    vols, lights = CASES[case]
    scene = Scene(CAM, vols, lights, background=[0.05, 0.1, 0.2])
    single = renderer.render(scene, RenderSettings(method=method, pixels_per_voxel=0)).rgba
    one = RenderSettings(method=method, pixels_per_voxel=0, multiple_scattering=MultipleScattering(1, 0.9, 0.1, 0.2))
    np.testing.assert_array_equal(renderer.render(scene, one).rgba, single)


@pytest.mark.parametrize("method", SETTINGS)
@pytest.mark.parametrize("phase", [{"type": "isotropic"}, {"type": "hg", "g": 0.6},
                                   {"type": "mix", "lobes": [{"type": "hg", "g": 0.8, "weight": 0.7},
                                                             {"type": "rayleigh", "weight": 0.3}]}])
def test_octaves_in_slab_lit_from_behind_camera(renderer, method, phase):
    # test_analytic's slab, the sun behind the camera: at depth t octave n's light has come
    # through optical depth c^n sigma_t t and goes back through sigma_t t, so
    # L = albedo E sum_n w_n a^n p(-1; g b^n) (1 - exp(-(1 + c^n) sigma_t d)) / (1 + c^n),
    # w_0 = 1 and the buildup w_n = 1 - exp(-sigma_t D) beyond (D the model's length d)
    sigma_t, depth, E, albedo = 4.0, 1.0, 3.0, np.array([0.9, 0.6, 0.3])
    mat = Material(sigma_t=sigma_t, albedo=albedo, phase=phase)
    scene = slab_scene(sigma_t, depth, mat, [DirectionalLight([0, 0, 1], [E] * 3)], n=(8, 8, 256))
    f = renderer.render(scene, RenderSettings(**SETTINGS[method], multiple_scattering=OCTAVES))
    a, c = OCTAVES.a, OCTAVES.c
    buildup = [1.0] + [1 - np.exp(-sigma_t * OCTAVES.d)] * (OCTAVES.octaves - 1)
    octaves = [buildup[n] * a ** n * OCTAVES.octave_phase(mat.phase, n)(-1.0)
               * (1 - np.exp(-(1 + c ** n) * sigma_t * depth)) / (1 + c ** n) for n in range(OCTAVES.octaves)]
    np.testing.assert_allclose(centre(f)[:3], albedo * E * sum(octaves), rtol=SLAB_SINGLE_SCATTER_RTOL)
    # each octave shows: the octaves beyond the first are a third or more of the light
    assert sum(octaves[1:]) > 0.3 * octaves[0]


def isotropic_cloud_scene(attenuation=None):
    vol = Volume(smooth_density((21, 25, 23), seed=4), [-1, -1.2, -1.1], [1, 1.2, 1.1],
                 Material(sigma_t=8.0, albedo=[0.95, 0.8, 0.6], phase={"type": "isotropic"},
                          attenuation=attenuation or Attenuation()), name="cloud")
    return Scene(Camera([0.4, 0.5, -5], [0, 0, 0], fov_y=35, width=27, height=23), [vol],
                 [DirectionalLight([0.3, -1, 0.5], [2, 3, 4])])


@pytest.mark.parametrize("way", WAYS)
@pytest.mark.parametrize("ms", [OCTAVES, MultipleScattering(8, 1.0, 0.0, 0.0, 0.0),
                                MultipleScattering(3, 0.5, 1.0, 1.0, 0.0)])
def test_octaves_never_exceed_the_light_that_reaches_the_medium(renderer, way, ms):
    # Energy. Per unit extinction a point scatters albedo E T p of single scattering; octave
    # n scatters albedo a^n E T^(c^n) p_n, at most a^n of what the point would scatter if the
    # full sun reached it, so all octaves scatter at most albedo E sum_n a^n (= albedo E (1 -
    # a^N) / (1 - a), at most albedo E / (1 - a)) in all (p_n integrates to 1; an isotropic
    # phase makes it albedo E sum_n a^n / (4 pi) toward every direction). A pixel gathers
    # that through its ray's transmittance: L <= bound * (1 - T) = bound * alpha, with
    # equality where every point receives the full sun (the attenuation curve's scale 0:
    # no self-shadowing) and the buildup is 1 (d = 0), which checks the sum of a^n exactly.
    m = isotropic_cloud_scene().volumes[0].material
    bound = m.albedo * np.array([2, 3, 4]) * sum(ms.a ** n for n in range(ms.octaves)) / (4 * np.pi)
    settings = RenderSettings(**WAYS[way], multiple_scattering=ms)
    lit = renderer.render(isotropic_cloud_scene(), settings).rgba
    assert lit[..., 3].max() > 0.9
    assert np.all(lit[..., :3] <= bound * (lit[..., 3:] * (1 + KERNEL_VS_REFERENCE_RTOL) + ALPHA_ROUNDING_ATOL))
    full_sun = renderer.render(isotropic_cloud_scene(Attenuation(scale=0.0)), settings).rgba
    if ms.d == 0:
        close(full_sun[..., :3], bound * full_sun[..., 3:])
    else:  # the buildup only takes light away
        assert np.all(full_sun[..., :3] <= bound * (full_sun[..., 3:] * (1 + KERNEL_VS_REFERENCE_RTOL)
                                                    + ALPHA_ROUNDING_ATOL))
    # shadowed, the octaves' light stays inside the bound, well inside unless c = 0 (octaves
    # beyond the first see no shadow then)
    assert lit[..., :3].sum() < (0.9 if ms.c > 0 else 1.0) * full_sun[..., :3].sum()


@pytest.mark.parametrize("way", WAYS)
def test_brightness_rises_with_a(renderer, way):
    scene = ways_scene()
    # d = 0: each step of a shows in full (the buildup would only scale them down)
    frames = [renderer.render(scene, RenderSettings(**WAYS[way],
                                                    multiple_scattering=MultipleScattering(3, a, 0.5, 0.5, 0.0))).rgba
              for a in (0.0, 0.25, 0.5, 0.75, 1.0)]
    totals = [f[..., :3].sum() for f in frames]
    assert all(t1 > 1.02 * t0 for t0, t1 in zip(totals, totals[1:])), totals
    for f0, f1 in zip(frames, frames[1:]):
        assert np.all(f1[..., :3] >= f0[..., :3] * (1 - KERNEL_VS_REFERENCE_RTOL))
        np.testing.assert_array_equal(f1[..., 3], f0[..., 3])  # the eye's transmittance is a's business nowhere


# Between them every kernel variant of the octaves: the sweep's shading passes (first and
# later lights, lamps, a lamp inside, mixes, surface terms with a curve, brick by brick,
# groups with the global buffer), the slice compositor per voxel and per ray (one lobe and a
# mix), raytrace's shadow rays with all of these.
TWIN_CASES = ["several-lights", "point-inside", "mixed-phase", "surface-curve-lobes", "sparse-bricks-two-lights",
              "overlap-over-add"]


@pytest.mark.parametrize("case", TWIN_CASES)
@pytest.mark.parametrize("method", ["zbuffer", "raytrace"])
def test_octaves_match_their_twins(renderer, case, method):
    vols, lights = CASES[case]
    scene = Scene(CAM, vols, lights, background=[0.05, 0.1, 0.2])
    settings = RenderSettings(method=method, pixels_per_voxel=0, multiple_scattering=OCTAVES)
    packed = pack_scene(scene)
    expected = ref.zbuffer_reference(packed, settings) if method == "zbuffer" else ref.raytrace_reference(packed, settings)
    close(renderer.render(scene, settings).rgba, expected)


@pytest.mark.parametrize("way", ["voxel-slices", "ray-slices"])
@pytest.mark.parametrize("phase", ["hg", "mix"])
@pytest.mark.parametrize("octaves", [2, 8])
def test_octaves_in_the_slice_compositor_match_their_twins(renderer, way, phase, octaves):
    scene = ways_scene(**({"phase": MIX} if phase == "mix" else {}))
    settings = RenderSettings(**WAYS[way], multiple_scattering=MultipleScattering(octaves, 0.7, 0.6, 0.3))
    f = renderer.render(scene, settings)
    assert (f.metadata["composite"], f.metadata["shading"]) == ("slices", SHADED[way])
    close(f.rgba, ref.zbuffer_reference(pack_scene(scene), settings))


def test_zbuffer_octaves_against_raytrace_octaves(renderer):
    # the two methods stay comparable: the same octaves on the sweep's transmittance and on
    # the shadow rays' agree as single scattering does (test_accuracy's bound)
    from .tolerances import ZBUFFER_VS_RAYTRACE_RRMS
    scene = Scene(Camera([0, 0.5, -4], [0, 0, 0], fov_y=35, width=32, height=32),
                  [Volume(smooth_density((32, 32, 32), seed=2), [-1, -1, -1], [1, 1, 1],
                          Material(sigma_t=6.0, albedo=0.9, phase={"type": "hg", "g": 0.3}))],
                  [DirectionalLight([0.5, -1, 0.4], [3, 3, 3]), PointLight([1.5, 1.2, -1.5], [6, 6, 6])])
    settings = dict(multiple_scattering=OCTAVES)
    z = renderer.render(scene, RenderSettings(**settings)).rgba
    r = renderer.render(scene, RenderSettings(method="raytrace", step=0.5, shadow_step=0.5, **settings)).rgba
    assert rrms(z, r) < ZBUFFER_VS_RAYTRACE_RRMS


def test_settings_check_their_octaves():
    assert RenderSettings().multiple_scattering.octaves == 1
    s = RenderSettings(multiple_scattering={"octaves": 3})
    assert s.multiple_scattering == MultipleScattering(3)
    assert s.as_dict()["multiple_scattering"]["octaves"] == 3
    # `true` is the fitted model, `false` single scattering
    assert RenderSettings(multiple_scattering=True).multiple_scattering == MultipleScattering(FITTED_OCTAVES)
    assert RenderSettings(multiple_scattering=False).multiple_scattering == MultipleScattering(1)
    for bad, words in [({"octaves": 0}, "'multiple_scattering.octaves'"), ({"octaves": 9}, "1 to 8"),
                       ({"octaves": 2.5}, "integer"), ({"octaves": True}, "integer"), ({"a": 1.5}, "'multiple_scattering.a'"),
                       ({"c": -0.1}, "[0, 1]"), ({"b": float("nan")}, "'multiple_scattering.b'"),
                       ({"d": -0.1}, "'multiple_scattering.d'"), ({"d": float("inf")}, "world length"),
                       ({"e": 1}, "unknown key"), (3, "a table")]:
        with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
            RenderSettings(multiple_scattering=bad)


@pytest.mark.parametrize("value", [True, False, {"octaves": 2}])
def test_config_picks_the_fitted_model(tmp_path, value):
    # `multiple_scattering = true` and `{octaves = N}` in a config take the fitted a, b, c, d
    import copy
    from skyfire.pipelines.config import load_config
    from .test_config import BASE, write_config
    data = copy.deepcopy(BASE)
    data.setdefault("render", {})["multiple_scattering"] = value
    _, settings = load_config(write_config(tmp_path, data)).scene(1)
    octaves = value["octaves"] if isinstance(value, dict) else FITTED_OCTAVES if value else 1
    assert settings.multiple_scattering == MultipleScattering(octaves, FITTED_A, FITTED_B, FITTED_C, FITTED_D)


def test_octave_phase_scales_every_lobe():
    ms = MultipleScattering(3, b=0.5)
    p = Phase.from_spec({"type": "mix", "lobes": [{"type": "hg", "g": 0.8, "weight": 3},
                                                  {"type": "cornette_shanks", "g": -0.4}, {"type": "rayleigh"}]})
    q = ms.octave_phase(p, 2)
    assert [l.g for l in q.lobes] == [0.2, -0.1, 0.0]
    np.testing.assert_array_equal(q.weights, p.weights)


def test_octave_table_holds_each_octaves_constants():
    # what the slice compositor's shading per ray reads per octave (kernels/composite.cl,
    # composite_ray_light, with shade.h's octave_phase): a^n, c^n and the
    # octave's phase as Phase.coefficients; the rows past the octaves are zeros
    ms = MultipleScattering(3, a=0.6, b=0.5, c=0.4)
    phases = [Phase.from_spec({"type": "hg", "g": 0.8}), Phase.from_spec(MIX)]
    table = ms.octave_table(phases)
    assert table.shape == (2, MAX_OCTAVES - 1, OCTAVE_ROW) and table.dtype == np.float32
    mu = np.linspace(-1, 1, 21)
    for v, phase in enumerate(phases):
        for n in (1, 2):
            row = table[v, n - 1].astype(np.float64)
            np.testing.assert_allclose(row[:2], [0.6 ** n, 0.4 ** n], rtol=1e-7)
            A, C, E, F = row[4:].reshape(-1, 4).T[:, :, None]
            np.testing.assert_allclose((A * (1 + C * mu * mu) / (E + F * mu) ** 1.5).sum(0),
                                       ms.octave_phase(phase, n)(mu), rtol=1e-6)
    assert not table[:, 2:].any()


@pytest.mark.parametrize("ms", [MultipleScattering(FITTED_OCTAVES), MultipleScattering(8, 0.9, 0.6, 0.9),
                                MultipleScattering(2, 0.3, 0.5, 0.1)])
@pytest.mark.parametrize("phase", [{"type": "hg", "g": 0.95}, {"type": "hg", "g": -0.6}, MIX])
def test_octave_sum_table_against_the_sum(ms, phase):
    # what the sweep's shading and raytrace look up (kernels/shade.h, octave_sum, and its twin)
    # against the octaves' sum itself, from full sun to MIN_OCTAVE_T and at both ends of mu,
    # where the octaves' lobes peak; the kernels' copy of the table's shape is the module's
    import re
    from skyfire.kernels import __file__ as kernels
    from skyfire.render import multiscatter
    header = (Path(kernels).parent / "shade.h").read_text()
    for name in ("SUM_MU_CELLS", "SUM_SHIFT", "SUM_KEY_MIN", "SUM_T_NODES"):
        assert int(re.search(rf"#define {name} (\d+)", header).group(1)) == getattr(multiscatter, name), name
    phase = Phase.from_spec(phase)
    rng = np.random.default_rng(5)
    mu = np.concatenate([[-1.0, -0.999, 0.0, 0.999, 1.0], rng.uniform(-1, 1, 4000)])[:, None]
    T = np.concatenate([[1.0, 0.5, 1e-20, 1e-37], 10.0 ** -rng.uniform(0, 37, 300)])[None, :]
    table = ms.sum_table([phase])
    assert table.shape == (1, SUM_TABLE) and table.dtype == np.float32
    np.testing.assert_allclose(tabulated_sum(table[0], mu, T), ms.higher(phase, mu, T), rtol=OCTAVE_SUM_TABLE_RTOL)
    # no octave beyond the first: the sum is exactly 0 (one octave: no table, nothing reads it)
    assert not MultipleScattering(3, 0.0).sum_table([phase]).any()
    assert MultipleScattering(1, 0.8).sum_table([phase]).shape == (1, 1)


def test_bench_without_mitsuba_says_how_to_get_it(monkeypatch, tmp_path, capsys):
    import sys
    from skyfire.pipelines.cli import main
    monkeypatch.setitem(sys.modules, "mitsuba", None)  # as where it is not installed
    assert main(["bench", "multiscatter", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "pip install -e '.[reference]'" in err and "a dependency of skyfire" not in err, err


@pytest.mark.mitsuba
def test_fitted_octaves_against_mitsuba():
    # The defaults were fitted to full multiple scattering (docs/multiscatter.md); here a
    # small smooth blob (not a fitted scene: 40^3, its own sun and view) against Mitsuba 3's
    # volpath of unlimited depth: the default octaves (`true`) at least halve single
    # scattering's error and bring its total brightness (a sixth of the reference's here)
    # near the reference's. Skipped without Mitsuba (tests/conftest.py says why).
    from skyfire.pipelines import mitsuba_reference as mr
    from skyfire.pipelines.bench import at_pixels, lattice
    from skyfire.phenomena.fields import fractal_blob
    from skyfire.render import Renderer
    from .tolerances import MITSUBA_BRIGHTNESS_RATIO, MITSUBA_HALVING
    renderer = Renderer()  # its own context: not the session's, which other tests' programs fill
    vol = Volume(fractal_blob((40, 40, 40), roughness=0.1, seed=3), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=10.0, albedo=0.95, phase={"type": "hg", "g": 0.6}))
    scene = Scene(Camera([0.5, 0.6, -3.5], [0, 0, 0], fov_y=40, width=40, height=30), [vol],
                  [DirectionalLight([-0.3, -0.8, 0.6], [3, 3, 3])])
    single = renderer.render(scene, RenderSettings()).rgba
    px = lattice(40, 30, 150)
    px = px[at_pixels(single, px)[:, 3] > 0.01]
    full, _ = mr.render(scene, px, -1, 512, passes=4)
    octaves = renderer.render(scene, RenderSettings(multiple_scattering=True)).rgba
    before, after = rrms(at_pixels(single, px), full), rrms(at_pixels(octaves, px), full)
    assert after < MITSUBA_HALVING * before, (before, after)
    ratio = at_pixels(octaves, px)[:, :3].sum() / full.sum()
    assert 1 / MITSUBA_BRIGHTNESS_RATIO < ratio < MITSUBA_BRIGHTNESS_RATIO, ratio


@pytest.mark.parametrize("way", ["rays", "slices", "slices, warped", "raytrace"])
def test_aov_layers_hold_the_octaves(renderer, way):
    # the AOVs (test_aovs) with multiple scattering: the scattered light's layer is the
    # octaves' light (the frame without emission), the layers still add up to the beauty
    import dataclasses
    from .test_aovs import BACKGROUND, WAYS as AOV_WAYS, scenes
    scene = scenes()["fire"]
    settings = dataclasses.replace(AOV_WAYS[way], multiple_scattering=OCTAVES)
    frame = renderer.render(scene, settings, aovs=True)
    a = frame.aovs
    close(frame.rgba[..., :3], a["scatter"] + a["emission"] + np.float32(BACKGROUND) * a["transmittance"])
    quiet = [dataclasses.replace(v, material=dataclasses.replace(v.material, emission=None)) for v in scene.volumes]
    lit = renderer.render(dataclasses.replace(scene, volumes=quiet, background=np.zeros(3)), settings).rgba
    single = renderer.render(scene, AOV_WAYS[way], aovs=True).aovs["scatter"]
    assert a["scatter"].sum() > 1.1 * single.sum()
    close(a["scatter"], lit[..., :3])
