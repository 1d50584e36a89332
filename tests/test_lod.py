"""Level of detail (render/lod.py): quality "auto" within its tolerance of a converged
raytrace and cheaper than "high", coarser far away, volumes out of sight not rendered
unless they shadow what is seen, the presets, the config's errors, what was chosen in the
frame's header and on the command line."""
import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from skyfire.phenomena import Cloud
from skyfire.render import Camera, DirectionalLight, Material, PointLight, RenderSettings, Scene, Volume, lod
from skyfire.render.metrics import relative_rms as rrms

from .conftest import smooth_density
from .test_config import toml_dumps
from skyfire.pipelines.lod_bench import config_scene

from .tolerances import (GRID_FIT_RTOL, MERGED_MOMENTS_RTOL, MERGED_PARTICLES_RRMS, RESAMPLE_ALIAS, RESAMPLE_ATOL,
                         SHADOWED_LIGHT_FRACTION)


def cloud_scene(distance=3.5, background=(0.3, 0.4, 0.6), width=48, height=36):
    """The small cloud of test_cloud_render.py (400 particles, 3 sizes) seen from `distance`
    before a sky-blue background."""
    cloud = Cloud(count=400, seed=5, bbox_min=(-1, 0, -1), bbox_max=(1, 1, 1), levels=3)
    vol = Volume(cloud.metaballs(resolution=64), name="cloud",
                 material=Material(sigma_t=2.0, albedo=0.9, phase={"type": "hg", "g": 0.4}))
    look = np.array([0.0, 0.45, 0.0])
    away = np.array([0.3, 0.35, -3.5]) / np.linalg.norm([0.3, 0.35, -3.5])
    return Scene(Camera(look + away * distance, look, fov_y=40, width=width, height=height), [vol],
                 [DirectionalLight([0.5, -1, 0.3], [3, 3, 3])], background=list(background))


def converged(renderer, scene):
    return renderer.render(scene, RenderSettings(method="raytrace", step=0.5, shadow_step=0.5)).rgba


def composite_samples(frame) -> float:
    """Samples the compositor takes: the composite's pixels times the planes through the box."""
    lod_info = frame.metadata["lod"]
    return lod_info["voxels"] * lod_info["pixels_per_voxel"] ** 2 / lod_info["step"]


@pytest.mark.parametrize("tolerance", [0.02, 0.05])
def test_auto_meets_its_tolerance_and_costs_less_than_high(renderer, tolerance):
    scene = cloud_scene()
    ref = converged(renderer, scene)
    auto = renderer.render(scene, RenderSettings(quality="auto", tolerance=tolerance))
    high = renderer.render(scene, RenderSettings(quality="high"))
    chosen = auto.metadata["lod"]
    assert chosen["predicted_rrms"] <= tolerance
    assert rrms(auto.rgba, ref) < tolerance
    assert chosen["voxels"] < high.metadata["lod"]["voxels"]
    assert composite_samples(auto) < composite_samples(high)
    # the frame was rendered with what was chosen
    assert {k: auto.metadata["settings"][k] for k in ("pixels_per_voxel", "step", "shadow_spacing")} == \
        {k: chosen[k] for k in ("pixels_per_voxel", "step", "shadow_spacing")}


def test_auto_on_black_meets_its_tolerance(renderer):
    # no background to share the error with: the cloud's own error is the frame's
    scene = cloud_scene(background=(0, 0, 0))
    auto = renderer.render(scene, RenderSettings(quality="auto", tolerance=0.05))
    assert rrms(auto.rgba, converged(renderer, scene)) < 0.05


def test_moving_the_camera_away_lowers_the_resolution_within_the_tolerance(renderer):
    shapes = []
    for distance in (3.5, 7.0, 14.0):
        scene = cloud_scene(distance)
        frame = renderer.render(scene, RenderSettings(quality="auto", tolerance=0.02))
        assert rrms(frame.rgba, converged(renderer, scene)) < 0.02, distance
        shapes.append(frame.metadata["lod"]["volumes"]["cloud"]["shape"])
    voxels = [np.prod(s) for s in shapes]
    assert voxels[0] > voxels[1] > voxels[2], shapes


def two_boxes(sun_direction):
    """A grid cloud in view, and a second box behind the camera."""
    seen = Volume(smooth_density((20, 20, 20), seed=4), [-1, -1, -1], [1, 1, 1],
                  Material(sigma_t=4.0, albedo=0.9), name="seen")
    behind = Volume(smooth_density((16, 16, 16), seed=2) * 3, [-1, -1, -7], [1, 1, -5],
                    Material(sigma_t=8.0, albedo=0.9), name="behind")
    cam = Camera([0, 0, -4], [0, 0, 0], fov_y=40, width=32, height=24)
    return Scene(cam, [seen, behind], [DirectionalLight(sun_direction, [3, 3, 3])], background=[0, 0, 0])


def swept(renderer, scene, settings):
    """The frame, and the names of the volumes the light sweep was given."""
    names = []
    run = renderer.sweep.run

    def counting(packed, *args, **kwargs):
        names.append([v.name for v in packed.scene.volumes])
        return run(packed, *args, **kwargs)

    renderer.sweep.run = counting
    try:
        return renderer.render(scene, settings), names
    finally:
        renderer.sweep.run = run


def test_a_volume_behind_the_camera_costs_no_sweep_unless_it_shadows(renderer):
    auto = RenderSettings(quality="auto")
    # the sun from above: the box behind the camera shadows nothing in view
    scene = two_boxes([0, -1, 0])
    frame, names = swept(renderer, scene, auto)
    assert names == [["seen"]]
    assert frame.metadata["lod"]["volumes"]["behind"]["state"] == "culled"
    alone, _ = swept(renderer, dataclasses.replace(scene, volumes=scene.volumes[:1]), auto)
    np.testing.assert_array_equal(frame.rgba, alone.rgba)
    # the sun from behind the camera: the box is between the sun and the cloud, swept
    scene = two_boxes([0, 0, 1])
    frame, names = swept(renderer, scene, auto)
    assert names == [["seen", "behind"]]
    assert frame.metadata["lod"]["volumes"]["behind"]["state"] == "shadow"
    used = RenderSettings(**{k: frame.metadata["settings"][k] for k in ("pixels_per_voxel", "step", "shadow_spacing")})
    full = renderer.render(scene, used).rgba
    bare = renderer.render(dataclasses.replace(scene, volumes=scene.volumes[:1]), used).rgba
    np.testing.assert_array_equal(frame.rgba, full)
    assert frame.rgba[..., :3].sum() < SHADOWED_LIGHT_FRACTION * bare[..., :3].sum()  # its shadow is there


def test_classify_point_light_and_frustum():
    scene = two_boxes([0, -1, 0])
    assert lod.classify(scene) == ["visible", "culled"]
    # a lamp behind the box behind the camera: its shadow falls on the cloud
    lamp = dataclasses.replace(scene, lights=[PointLight([0, 0, -12], [50, 50, 50])])
    assert lod.classify(lamp) == ["visible", "shadow"]
    # a lamp beside the cloud: the box behind the camera is not between them
    side = dataclasses.replace(scene, lights=[PointLight([6, 0, 0], [50, 50, 50])])
    assert lod.classify(side) == ["visible", "culled"]


def test_presets():
    scene = cloud_scene()
    for quality, preset in lod.PRESETS.items():
        chosen, settings, info = lod.choose(scene, RenderSettings(quality=quality))
        assert (settings.pixels_per_voxel, settings.step, settings.shadow_spacing) == \
            (preset.pixels_per_voxel, preset.step, preset.shadow_spacing)
        assert chosen.volumes[0].dims.max() == round(64 * preset.resolution)


@pytest.mark.parametrize("key, value, says", [
    ("quality", "best", "'quality': must be one of"),
    ("quality", 3, "'quality'"),
    ("tolerance", 0.0, "'tolerance': must be a relative RMS error in (0, 1)"),
    ("tolerance", 1.5, "'tolerance'"),
    ("tolerance", "small", "'tolerance'"),
])
def test_config_errors_name_the_key(tmp_path, key, value, says):
    from skyfire.pipelines.config import ConfigError, load_config
    np.save(tmp_path / "density.npy", smooth_density((8, 8, 8)))
    data = {"camera": {"position": [0.0, 0.0, -4.0], "look_at": [0.0, 0.0, 0.0], "width": 16, "height": 12},
            "render": {key: value},
            "volumes": [{"type": "grid", "file": "density.npy", "bbox_min": [-1.0, -1.0, -1.0],
                         "bbox_max": [1.0, 1.0, 1.0]}]}
    (tmp_path / "scene.toml").write_text(toml_dumps(data))
    with pytest.raises(ConfigError) as e:
        load_config(tmp_path / "scene.toml")
    assert f"[render] {says}" in str(e.value), str(e.value)


def test_the_choice_is_in_the_header_and_printed_with_verbose(tmp_path, capsys):
    from skyfire.pipelines.cli import main
    from skyfire.pipelines.export import read_header
    data = {"camera": {"position": [0.3, 0.8, -3.5], "look_at": [0.0, 0.45, 0.0], "width": 24, "height": 18},
            "render": {"quality": "auto", "tolerance": 0.05, "background": [0.3, 0.4, 0.6]},
            "lights": [{"type": "directional", "direction": [0.5, -1.0, 0.3], "irradiance": [3.0, 3.0, 3.0]}],
            "volumes": [{"type": "cloud", "count": 200, "seed": 5, "levels": 3, "bbox_min": [-1.0, 0.0, -1.0],
                         "bbox_max": [1.0, 1.0, 1.0], "sigma_t": 2.0, "name": "puff"}]}
    (tmp_path / "scene.toml").write_text(toml_dumps(data))
    assert main(["render", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "f.####.exr"), "--verbose"]) == 0
    header = read_header(tmp_path / "f.0001.exr")
    assert header["skyfire:used:quality"] == "auto"
    assert header["skyfire:used:predicted_rrms"] <= 0.05 * (1 + 1e-6)  # a float32 attribute
    shape = header["skyfire:used:volume:puff:shape"]
    out = capsys.readouterr().out
    assert "quality auto (tolerance 5 %" in out and f"puff {shape}" in out, out
    assert f"pixels_per_voxel {header['skyfire:used:pixels_per_voxel']:g}" in out


# ---- the example configs and the benches' scenes, small ----------------------------

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
# (config, width, particles at most): the configs' views at small images, their clouds
# and fireballs with fewer particles (what the calibration measured of such small
# versions, lod_bench.SMALL_COUNTS); cumulus, grid, explosion, lightning and storm are the
# benches' scenes
POINT_LIGHT_GAP = pytest.mark.xfail(strict=True, reason=(
    "the cloud's small particles (h / detail 1.16 at its resolution), not its point light (the sun alone errs as "
    "much): zbuffer is 12.6 % off at the config's settings and 7.1 % at high, the grid's reconstruction most of it; "
    "auto takes 346x150x231 voxels, 3 times high's, for 5.07 % (docs/lod.md, the point light's scene)"))
EXAMPLES = [("cumulus", 48, 15000), ("cumulus_sunset", 48, 15000), pytest.param("cloud_two_lights", 48, 15000,
                                                                                 marks=POINT_LIGHT_GAP),
            ("cloud_mesh", 48, 15000), ("grid", 48, None), ("explosion", 24, 1000),
            ("lightning", 48, None),
            ("storm", 48, 15000)]


def cost(frame) -> float:
    """A frame's work in the model's units (render/lod.py): splat and sweep per voxel, the
    composite's samples."""
    info = frame.metadata["lod"]
    return info["voxels"] * (lod.SPLAT_COST + lod.SWEEP_COST) + lod.COMPOSITE_COST * composite_samples(frame)


@pytest.mark.parametrize("name, width, count", EXAMPLES)
def test_auto_meets_its_tolerance_on_the_example_configs(renderer, monkeypatch, name, width, count):
    from skyfire.render.segments import SegmentSplat
    scene, _ = config_scene(CONFIGS / f"{name}.toml", width, max(1, round(width * 424 / 500)), count)
    ref = converged(renderer, scene)
    with monkeypatch.context() as m:  # the choice reads no bolt's channel off the host (seconds at 256^3)
        m.setattr(SegmentSplat, "to_arrays", lambda *_: pytest.fail("a bolt's grid built on the host"))
        auto = renderer.render(scene, RenderSettings(quality="auto", tolerance=0.05))
    high = renderer.render(scene, RenderSettings(quality="high"))
    assert rrms(auto.rgba, ref) < 0.05
    if "predicted_rrms" in auto.metadata["lod"]:
        assert auto.metadata["lod"]["predicted_rrms"] <= 0.05
        assert cost(auto) < cost(high)
    else:  # bolts alone, drawn straight into the image: nothing to choose, nothing built for the choice
        assert auto.metadata["lod"]["voxels"] == high.metadata["lod"]["voxels"]
        assert "nothing to choose" in lod.describe(auto.metadata["lod"])


# ---- particles far smaller than a pixel ---------------------------------------------

def test_merged_particles_keep_their_mass_centre_and_spread():
    # a clump of 40 particles, each under a hundredth of the box, in one cell of 4^3 across
    # it, and two large ones; integrated on a fine lattice around the clump (the density's
    # definition, render/metaballs.py), not from the particles' own sums
    from skyfire.phenomena.data import Metaballs
    rng = np.random.default_rng(3)
    at = np.array([0.25, -0.25, 0.25])
    centres = np.vstack([rng.normal(at, 0.03, (40, 3)), [[-0.5, 0.3, 0.0], [0.5, -0.4, -0.3]]])
    radius = np.concatenate([rng.uniform(0.01, 0.02, 40), [0.3, 0.25]])
    peak = np.concatenate([rng.uniform(0.5, 2.0, 40), [0.3, 0.4]])
    vol = Volume(Metaballs(centres.astype(np.float32), radius.astype(np.float32), {"density": peak.astype(np.float32)},
                           np.zeros((4, 4, 4), np.float32), np.zeros((3, 4)), 0.0, (32, 32, 32), [-1] * 3, [1] * 3),
                 name="clump")
    one = lod.merged(vol, 0.5)
    assert len(one.provider.particles) == 3
    axis = at[:, None] + np.arange(-0.2, 0.2, 0.005)[None, :] + 0.0025  # the large ones reach none of it
    x = np.stack(np.meshgrid(*axis, indexing="ij"), -1)
    moments = []
    for v in (vol, one):
        rho = v.provider.density_at(x)
        mass = rho.sum()
        centre = (rho[..., None] * x).sum((0, 1, 2)) / mass
        moments.append((mass, centre, (rho * ((x - centre) ** 2).sum(-1)).sum() / mass))
    (m0, c0, s0), (m1, c1, s1) = moments
    np.testing.assert_allclose(m1, m0, rtol=MERGED_MOMENTS_RTOL)
    np.testing.assert_allclose(c1, c0, atol=MERGED_MOMENTS_RTOL * 0.03)  # of the clump's spread
    np.testing.assert_allclose(s1, s0, rtol=MERGED_MOMENTS_RTOL)


def heap_scene(distance):
    """3000 particles of radius 0.02 and up (most at 0.02) in a 4 x 1.6 x 4 box, before a sky."""
    heap = Cloud(count=3000, seed=2, bbox_min=(-2, 0, -2), bbox_max=(2, 1.6, 2))
    vol = Volume(heap.metaballs(resolution=64), name="heap",
                 material=Material(sigma_t=20.0, albedo=0.9, phase={"type": "hg", "g": 0.6}))
    look = np.array([0.0, 0.7, 0.0])
    away = np.array([0.3, 0.35, -3.5]) / np.linalg.norm([0.3, 0.35, -3.5])
    return Scene(Camera(look + away * distance, look, fov_y=40, width=48, height=36), [vol],
                 [DirectionalLight([0.5, -1, 0.3], [3, 3, 3])], background=[0.3, 0.4, 0.6])


def test_particles_far_smaller_than_a_pixel_are_merged_within_the_tolerance(renderer):
    auto = RenderSettings(quality="auto", tolerance=0.05)
    _, _, near = lod.choose(heap_scene(7.5), auto)
    assert near["volumes"]["heap"]["particles"] == 3000  # a pixel there is 0.11 wide: nothing merges
    scene = heap_scene(60.0)
    frame = renderer.render(scene, auto)
    assert frame.metadata["lod"]["volumes"]["heap"]["particles"] < 3000 / 4
    # the same grid and settings with every particle
    chosen, used, _ = lod.choose(scene, auto)
    every = copy.copy(chosen.volumes[0].provider)
    every.particles = scene.volumes[0].provider.particles
    whole = renderer.render(dataclasses.replace(scene, volumes=[dataclasses.replace(chosen.volumes[0], channels=every)]),
                            dataclasses.replace(used, quality="default")).rgba
    assert rrms(frame.rgba, whole) < MERGED_PARTICLES_RRMS
    assert rrms(frame.rgba, converged(renderer, scene)) < 0.05


# ---- a grid's resolution (render/resample.py) -----------------------------------------

@pytest.mark.parametrize("n_old, n_new", [(24, 11), (11, 24), (17, 17 * 3)])
def test_resampled_grid_keeps_a_ramp_and_the_mean(n_old, n_new):
    from skyfire.render.resample import resample
    # a ramp along x: its cell means (down) and its values at the new centres (up) are the
    # ramp at the new centres, away from the half voxel at each face where the field is clamped
    x = (np.arange(n_old) + 0.5) / n_old
    ramp = resample(np.broadcast_to(x, (3, 5, n_old)), (4, 2, n_new))
    xs = (np.arange(n_new) + 0.5) / n_new
    inside = (xs > 1.5 / n_old) & (xs < 1 - 1.5 / n_old)
    np.testing.assert_allclose(ramp[..., inside], np.broadcast_to(xs[inside], (4, 2, inside.sum())), atol=RESAMPLE_ATOL)
    if n_new < n_old:  # a box filter keeps a bump's mean
        c = np.stack(np.meshgrid(x, x, x, indexing="ij"))
        bump = np.clip(0.16 - ((c - 0.5) ** 2).sum(0), 0, None)
        np.testing.assert_allclose(resample(bump, (n_new,) * 3).mean(), bump.mean(), rtol=RESAMPLE_ATOL / bump.mean())


def test_down_sampled_grid_is_filtered():
    from skyfire.render.resample import resample
    # a wave along x at 0.4 cycles a voxel, finer than the new grid resolves (40 -> 16 voxels:
    # 0.2 of the old voxel's frequency at most): a box filter 2.5 old voxels wide makes it its
    # mean, 0 (its response there is sinc(1) = 0); point samples of the field at the new
    # centres would alias it at 0.57 of its amplitude (inside: the faces' half voxels clamp)
    wave = np.broadcast_to(np.sin(2 * np.pi * 0.4 * np.arange(40)), (2, 2, 40))
    assert np.abs(resample(wave, (2, 2, 16))[..., 1:-1]).max() < RESAMPLE_ALIAS
    checker = (np.indices((8, 8, 8)).sum(0) % 2).astype(np.float32)
    grid = Volume(checker, [-1] * 3, [1] * 3, name="g")
    assert lod.resized(grid, lod.own_step(grid)) is grid  # at its own voxels, untouched
    assert lod.resized(grid, 2 * lod.own_step(grid)).shape == (4, 4, 4)


def test_auto_down_samples_a_grid_far_away_within_the_tolerance(renderer):
    # a smooth 64^3 grid before a sky: its share of the frame falls with its distance, and so
    # does the resolution auto resamples it to (render/resample.py), each frame within 5 %
    vol = Volume(smooth_density((64, 64, 64), seed=4), [-1, -1, -1], [1, 1, 1], Material(sigma_t=4.0, albedo=0.9),
                 name="fine")
    shapes = []
    for distance in (4.0, 12.0):
        scene = Scene(Camera([0, 0, -distance], [0, 0, 0], fov_y=40, width=32, height=24), [vol],
                      [DirectionalLight([0.5, -1, 0.3], [3, 3, 3])], background=[0.3, 0.4, 0.6])
        frame = renderer.render(scene, RenderSettings(quality="auto", tolerance=0.05))
        assert rrms(frame.rgba, converged(renderer, scene)) < 0.05, distance
        shapes.append(frame.metadata["lod"]["volumes"]["fine"]["shape"])
    assert 64 > max(shapes[0]) > max(shapes[1]), shapes


def test_the_grids_fit_recovers_a_known_model():
    # points made by a known grid model (pipelines/lod_bench.py, fit_grid): the fit predicts
    # them back, and its margin is 1 (no point above its prediction)
    from skyfire.pipelines.lod_bench import fit_grid
    truth = dataclasses.replace(lod.MODEL, grid_terms={"build": (0.01, 2.0), "composite": (0.03, 1.3),
                                                       "step": (0.02, 1.5), "spacing": (0.007, 1.4),
                                                       "resample": (0.05, 1.4)}, grid_beta=-1.0, grid_delta=1.5, grid=1.0)
    points = []
    for tau, fineness in ((0.8, 0.05), (1.6, 0.024), (6.9, 0.063), (2.3, 0.09)):
        for f in (1.0, 0.7, 0.5):
            for ppv, step, spacing in ((0.5, 1.0, 1), (1.0, 1.0, 1), (2.0, 1.0, 1), (3.0, 1.0, 1), (1.0, 0.5, 1),
                                       (1.0, 2.0, 1), (1.0, 1.0, 2)):
                x = {k: float(v) for k, v in lod.term_lengths(0.3 / f, 1.0, ppv, step, spacing, 0.3).items()}
                hd = lod.Holds(1.0, tau, 1.0, fineness, given=True)
                points.append({"x": x, "tau": tau, "fineness": fineness, "weight": 0.8,
                               "rrms": np.sqrt(0.8) * float(truth.volume_error(x, hd))})
    model = dataclasses.replace(lod.MODEL, **fit_grid(points))
    predicted = [np.sqrt(p["weight"]) * float(model.volume_error(p["x"], lod.Holds(1.0, p["tau"], 1.0, p["fineness"],
                                                                                    given=True))) for p in points]
    np.testing.assert_allclose(predicted, [p["rrms"] for p in points], rtol=GRID_FIT_RTOL)
    assert model.grid == pytest.approx(1.0, rel=GRID_FIT_RTOL)
