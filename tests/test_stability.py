"""Where methods fail: extreme densities, degenerate grids and lights along axes, diagonals
or inside the medium, cameras inside a volume. Every case must stay finite, and zbuffer
must stay close to the reference."""
import numpy as np
import pytest

from skyfire.render import (Camera, DirectionalLight, Material, PointLight, RenderSettings, Scene,
                            Volume)
from skyfire.pipelines import stability
from skyfire.render import reference as ref
from skyfire.render.composite import BLEND_BAND, blend_weight, composite_plan
from skyfire.render.gpu_scene import pack_scene
from skyfire.render.metrics import relative_rms as rrms

from .conftest import smooth_density
from .tolerances import (BLEND_SWITCH_RRMS, DEEP_INTERIOR_RRMS, KERNEL_VS_REFERENCE_ATOL, KERNEL_VS_REFERENCE_RTOL,
                         POINT_LIGHT_INSIDE_RRMS, POPPING_RATIO, STABILITY_RRMS, SWEEP_SWITCH_RRMS, THICK_SKIN_RTOL,
                         ZBUFFER_VS_RAYTRACE_RRMS)

CAM = Camera([0.3, 0.4, -4], [0, 0, 0], fov_y=35, width=24, height=20)


def both(renderer, scene):
    zb = renderer.render(scene, RenderSettings(pixels_per_voxel=0)).rgba
    rt = renderer.render(scene, RenderSettings(method="raytrace", step=0.5, shadow_step=0.5)).rgba
    assert np.all(np.isfinite(zb)) and np.all(np.isfinite(rt))
    return zb, rt


@pytest.mark.parametrize("sigma_t", [1e3, 1e5])
def test_very_dense_medium_stays_finite_and_opaque(renderer, sigma_t):
    vol = Volume(smooth_density((21, 23, 19)) + 0.5, [-1, -1, -1], [1, 1, 1], Material(sigma_t=sigma_t))
    zb, rt = both(renderer, Scene(CAM, [vol], [DirectionalLight([0.3, -1, 0.2], [3, 3, 3])]))
    centre = zb[10, 12]
    assert centre[3] == pytest.approx(1.0, abs=1e-4) and rt[10, 12, 3] == pytest.approx(1.0, abs=1e-4)
    assert np.all(zb[..., :3] >= 0)


@pytest.mark.parametrize("direction", [[0, -1, 0], [1, 0, 0], [0, 0, 1], [1, -1, 1], [1, 1, 0], [-1, -1, -1]],
                         ids=lambda d: "_".join(map(str, d)))
def test_lights_along_axes_and_diagonals(renderer, direction):
    # axis-parallel (zero in-plane shift, infinite slopes in the box test) and exact
    # diagonals (ties between sweep axes)
    vol = Volume(smooth_density((32, 32, 32), seed=2), [-1, -1, -1], [1, 1, 1], Material(sigma_t=6.0, albedo=0.9))
    zb, rt = both(renderer, Scene(CAM, [vol], [DirectionalLight(direction, [3, 3, 3])]))
    assert rrms(zb, rt) < ZBUFFER_VS_RAYTRACE_RRMS


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 7, 5), (9, 1, 3), (2, 2, 2)])
def test_degenerate_grids_match_the_reference(renderer, shape):
    rng = np.random.default_rng(3)
    vol = Volume(rng.uniform(0.2, 1.0, shape).astype(np.float32), [-1, -0.5, -0.7], [0.8, 0.6, 0.9],
                 Material(sigma_t=3.0, albedo=0.8))
    scene = Scene(CAM, [vol], [DirectionalLight([0.4, -1, 0.3], [2, 2, 2]), PointLight([1.5, 1.5, -1.5], [9, 9, 9])])
    settings = RenderSettings(pixels_per_voxel=0)
    got = renderer.render(scene, settings).rgba
    want = ref.zbuffer_reference(pack_scene(scene), settings)
    np.testing.assert_allclose(got, want, rtol=KERNEL_VS_REFERENCE_RTOL,
                               atol=KERNEL_VS_REFERENCE_ATOL * np.abs(want).max())


def inside_scene(light):
    vol = Volume(smooth_density((28, 28, 28), seed=6) * 0.5, [-1, -1, -1], [1, 1, 1], Material(sigma_t=3.0, albedo=0.9))
    cam = Camera([0.1, 0.05, -0.3], [0.2, 0.1, 1.0], fov_y=60, width=20, height=16)
    return Scene(cam, [vol], [light])


def test_camera_inside_the_medium(renderer):
    zb, rt = both(renderer, inside_scene(DirectionalLight([0.4, -1, 0.3], [3, 3, 3])))
    assert zb[..., 3].min() > 0  # every ray starts inside the medium
    assert rrms(zb, rt) < DEEP_INTERIOR_RRMS


def test_point_light_inside_the_medium(renderer):
    # six pyramid sweeps around the light; behind the camera, so no eye ray meets the
    # inverse-square singularity itself (in view, one pixel's error dominates any norm)
    zb, rt = both(renderer, inside_scene(PointLight([-0.2, 0.3, -0.6], [1, 1, 1])))
    assert rrms(zb, rt) < POINT_LIGHT_INSIDE_RRMS


def test_voxels_thick_along_the_light_converge_as_they_are_split(renderer):
    # every point of a voxel takes the transmittance at its centre: a slab one voxel thick
    # along the light (optical depth 3 through it) is far off, and splitting it along the
    # light converges to the reference (measured: 53 %, 27 %, 9.7 %, 2.6 %, 0.85 % for 1 to 16)
    errors = []
    for nz in (1, 2, 4, 8, 16):
        vol = Volume(np.full((nz, 16, 16), 0.5, np.float32), [-1, -1, -1], [1, 1, 1], Material(sigma_t=3.0, albedo=0.9))
        zb, rt = both(renderer, Scene(CAM, [vol], [DirectionalLight([0.1, 0.2, 1], [3, 3, 3])]))
        errors.append(rrms(zb[..., :3], rt[..., :3]))
    assert errors[0] > 0.25 and all(b < 0.6 * a for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < ZBUFFER_VS_RAYTRACE_RRMS, errors


def slab_transmittance(ext: float, light_cos: float, n: int = 8):
    """A homogeneous cube [-1, 1]^3 of extinction ext lit through its top face (y = 1) at
    cosine light_cos: its volume and the light's exact transmittance at the voxel centres."""
    vol = Volume(np.ones((n, n, n), np.float32), [-1, -1, -1], [1, 1, 1], Material(sigma_t=ext))
    y = -1 + (np.arange(n) + 0.5) * 2 / n
    T = np.broadcast_to(np.exp(-ext * (1 - y) / light_cos)[None, :, None], (n, n, n))
    return vol, T


@pytest.mark.parametrize("view_cos", [1.0, 0.6, 0.3])
def test_thick_voxels_see_the_lit_skin_as_single_scattering_does(view_cos):
    # the top face's voxels at optical depth 25 (the light at their centres 2e-8): their
    # light is the skin's, mu_l / (mu_l + mu_v) off a semi-infinite medium (the closed form);
    # at depth 1e-3 a voxel keeps its centre's
    light_cos = 0.7
    to_eye = np.array([np.sqrt(1 - view_cos ** 2), view_cos, 0.0])
    for ext, want in ((100.0, light_cos / (light_cos + view_cos)), (4e-3, None)):
        vol, T = slab_transmittance(ext, light_cos)
        got = ref.eye_weighted_transmittance(vol, T, np.ones(T.shape), np.broadcast_to(to_eye, T.shape + (3,)))
        top = got[4, -1, 4]
        if want is None:
            assert top == pytest.approx(T[4, -1, 4], rel=1e-5)
        else:
            assert top == pytest.approx(want, rel=THICK_SKIN_RTOL), (top, want)


@pytest.mark.parametrize("shading", ["ray", "voxel"])
def test_thick_voxels_kernels_match_their_twin(renderer, shading):
    # RenderSettings.thick_voxels on the thick cube: the pass before the slice compositor
    # (shading "ray"), before each light's shading pass and in the point lights' (two lamps
    # beside the sun); the light through the skin lifts the frame far from the one without
    scene = stability.CASES["thick-100"].build(SMALL, 1)
    if shading == "voxel":
        scene = Scene(scene.camera, scene.volumes,
                      [*scene.lights, PointLight([2.5, 2.5, -1.5], [9, 9, 9]), PointLight([1.5, 3, 2], [6, 6, 6])])
    on = RenderSettings(shading=shading, thick_voxels=True)
    got = renderer.render(scene, on).rgba
    want = ref.zbuffer_reference(pack_scene(scene), on)
    np.testing.assert_allclose(got, want, rtol=KERNEL_VS_REFERENCE_RTOL, atol=KERNEL_VS_REFERENCE_ATOL * want.max())
    off = renderer.render(scene, RenderSettings(shading=shading)).rgba
    assert rrms(off[..., :3], got[..., :3]) > 0.2


# --- the stability suite (skyfire.pipelines.stability; `skyfire bench stability` at full size)

SMALL = stability.SIZES["small"]


@pytest.mark.parametrize("name", stability.CASES)
def test_stability_case(renderer, name):
    # each frame finite, non-negative, alpha in [0, 1], within single scattering's energy
    # bound; the error under the case's documented bound and falling as quality rises
    case = stability.CASES[name]
    row = stability.measure(renderer, case, SMALL)
    for level in row.levels:
        assert level["checks"].ok, (level["label"], level["checks"].failures())
    if row.reference_checks is not None:
        assert row.reference_checks.ok, ("reference", row.reference_checks.failures())
    assert row.errors[0] < STABILITY_RRMS[name], row.errors
    assert stability.converges(row.errors, STABILITY_RRMS[name]), row.errors


def test_energy_bound_is_tight_and_fails_on_too_much_light(renderer):
    # lit from behind the camera, the brightest pixels reach 90 % of the bound; the same
    # frame with 20 % more light breaks it
    scene = stability.CASES["sun-behind-camera"].build(SMALL, 1)
    settings = RenderSettings()
    rgba = renderer.render(scene, settings).rgba
    assert 0.9 < stability.check(scene, rgba, settings).bound_ratio <= 1.0
    brighter = rgba.copy()
    brighter[..., :3] *= 1.2
    assert not stability.check(scene, brighter, settings).ok


def test_subnormal_densities_render_as_zeros(renderer):
    # float32 subnormals are flushed (-cl-denorms-are-zero): the same frame as with zeros
    # there, and a grid of nothing but subnormals is empty, in both methods
    vol = stability.subnormal_cloud(SMALL.voxels)
    d = vol.channels["density"]
    assert ((d > 0) & (d < np.finfo(np.float32).tiny)).sum() > 500
    zeroed = Volume(np.where(d < np.finfo(np.float32).tiny, 0, d), vol.bbox_min, vol.bbox_max, vol.material)
    empty = Volume(np.full_like(d, 1e-42), vol.bbox_min, vol.bbox_max, vol.material)
    cam = stability.camera(SMALL, stability.EYE)
    for settings in (RenderSettings(), RenderSettings(method="raytrace")):
        a, b = (renderer.render(Scene(cam, [v], [stability.SUN]), settings).rgba for v in (vol, zeroed))
        np.testing.assert_allclose(a, b, rtol=KERNEL_VS_REFERENCE_RTOL, atol=KERNEL_VS_REFERENCE_ATOL * b.max())
        assert renderer.render(Scene(cam, [empty], [stability.SUN]), settings).rgba[..., 3].max() == 0.0


def test_orbit_across_the_slice_axis_switch_does_not_pop(renderer):
    # the camera orbits the cloud from 35 to 59 degrees in 48 frames, across 45, where the
    # slice compositor's principal axis switches from z to x: the frame-to-frame change of
    # zbuffer's error (what flickers beyond raytrace's own change) has no step that stands
    # out of the steps around it (measured 2.67 times with the switch a step, 5.0 % against
    # 0.8-1.9 %; 1.62 with the two axes blended across it)
    _, scenes = stability.sequence("orbit", SMALL)
    axes = [composite_plan(pack_scene(s), RenderSettings()).axis for s in scenes]
    assert axes[0] == 2 and axes[-1] == 0
    zb = [renderer.render(s).rgba for s in scenes]
    rt = [renderer.render(s, RenderSettings(**stability.CONVERGED)).rgba for s in scenes]
    change = stability.flicker(zb, rt)
    assert stability.popping(change["method"]) < POPPING_RATIO, change["method"]


def test_slice_axis_switch_has_no_jump(renderer):
    # 0.02 degrees of orbit either side of where the slice compositor's principal axis
    # switches from z to x: each frame is both axes' composites half and half, so the frame
    # and its AOV layers barely change (measured 0.14 %; 4.4 % with the axes switched
    # outright); depth is the heavier axis's
    scenes = [stability.orbit_scene(SMALL, azimuth) for azimuth in (44.99, 45.01)]
    plans = [composite_plan(pack_scene(s), RenderSettings()) for s in scenes]
    assert [p.axis for p in plans] == [2, 0] and all(p.blend[1] == pytest.approx(0.5, abs=1e-3) for p in plans)
    a, b = (renderer.render(s, aovs=True) for s in scenes)
    assert rrms(a.rgba, b.rgba) < BLEND_SWITCH_RRMS
    for layer in ("scatter", "transmittance"):
        assert rrms(a.aovs[layer], b.aovs[layer]) < BLEND_SWITCH_RRMS, layer
    # either side, the blend of the beauty is the blend of its layers
    np.testing.assert_allclose(a.aovs["scatter"], a.rgba[..., :3], rtol=KERNEL_VS_REFERENCE_RTOL,
                               atol=KERNEL_VS_REFERENCE_ATOL * a.rgba.max())


def test_sun_across_the_sweep_axis_switch_has_no_jump(renderer, monkeypatch):
    # a sun 0.02 degrees of azimuth either side of where the light sweep's axis switches
    # from z to x: each frame's transmittance is both axes' sweeps half and half, so the
    # frame barely changes (measured 0.035 %; 0.54 % with the axes switched outright), and the
    # blended frame is the twin's
    from skyfire.render import sweep
    scenes = [stability.sun_scene(SMALL, azimuth) for azimuth in (44.99, 45.01)]
    for s, axis in zip(scenes, (2, 0)):
        (main, _), (second, w) = sweep.directional_sweeps(pack_scene(s).lights[0, 0], s.volumes[0])
        assert main[0] == axis and second[0] == 2 - axis and w == pytest.approx(0.5, abs=1e-3)
    a, b = (renderer.render(s).rgba for s in scenes)
    assert rrms(a, b) < SWEEP_SWITCH_RRMS
    np.testing.assert_allclose(a, ref.zbuffer_reference(pack_scene(scenes[0]), RenderSettings()),
                               rtol=KERNEL_VS_REFERENCE_RTOL, atol=KERNEL_VS_REFERENCE_ATOL * a.max())
    monkeypatch.setattr(sweep, "SWEEP_BLEND_BAND", 0.0)  # the switch outright: the jump this removes
    a, b = (renderer.render(s).rgba for s in scenes)
    assert rrms(a, b) > 4 * SWEEP_SWITCH_RRMS


def test_blend_weight_falls_smoothly_to_zero_across_the_band():
    gaps = np.linspace(0, BLEND_BAND, 41)
    w = np.array([blend_weight(g) for g in gaps])
    assert w[0] == 0.5 and w[-1] == 0.0 and blend_weight(2 * BLEND_BAND) == 0.0
    assert np.all(np.diff(w) <= 0) and np.abs(np.diff(w)).max() < 0.03  # no step inside the band
