"""Analytic ground truth: homogeneous media with closed-form answers, for both methods."""
import numpy as np
import pytest

from skyfire.render.metrics import relative_rms as rrms
from skyfire.render import (AmbientLight, Camera, DirectionalLight, Material, Phase, PointLight,
                            RenderSettings, Scene, Volume)

from .conftest import smooth_density
from .tolerances import (HOMOGENEOUS_EXACT_RTOL, HOMOGENEOUS_SLICES_RTOL, RAYTRACE_CONVERGED_RRMS,
                         SLAB_SINGLE_SCATTER_RTOL)

# zbuffer composites by slices (shear-warp) by default for one volume; both ways are
# held to the closed forms (slices within HOMOGENEOUS_SLICES_RTOL, for the warp). Under one
# directional light the slice compositor can also do the shading (RenderSettings.shading).
SETTINGS = {"zbuffer-slices": dict(method="zbuffer", composite="slices", shading="voxel"),
            "zbuffer-rays": dict(method="zbuffer", composite="rays"),
            "raytrace": dict(method="raytrace"),
            "zbuffer-slices-ray-shading": dict(method="zbuffer", composite="slices", shading="ray"),
            # light rays 2 voxels apart: a homogeneous medium's depth toward the light is
            # linear across the light, which the bilinear between rays reproduces exactly
            "zbuffer-slices-spaced-light-rays": dict(method="zbuffer", composite="slices", shading="voxel",
                                                     shadow_spacing=2)}
METHODS = [m for m in SETTINGS if m != "zbuffer-slices-ray-shading"]


def settings_for(method, **kw):
    return RenderSettings(**SETTINGS[method], **kw)


def exact_rtol(method):
    return HOMOGENEOUS_SLICES_RTOL if method.startswith("zbuffer-slices") else HOMOGENEOUS_EXACT_RTOL


def slab_scene(sigma_t, depth, material=None, lights=(), n=(8, 8, 32), background=(0, 0, 0)):
    """A homogeneous slab [-1, 1]^2 x [0, depth] seen face-on from z = -3; the centre pixel's
    ray crosses it along z."""
    mat = material or Material(sigma_t=sigma_t)
    vol = Volume(np.ones(n[::-1], np.float32), [-1, -1, 0], [1, 1, depth], mat)
    cam = Camera([0, 0, -3], [0, 0, 0], fov_y=10, width=9, height=9)
    return Scene(cam, [vol], list(lights), background=background)


def centre(frame):
    return frame.rgba[4, 4]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("sigma_t,depth", [(0.5, 1.0), (3.0, 0.7), (20.0, 0.3)])
def test_slab_transmittance(renderer, method, sigma_t, depth):
    bg = np.array([0.2, 0.5, 1.0])
    f = renderer.render(slab_scene(sigma_t, depth, background=bg), settings_for(method))
    T = np.exp(-sigma_t * depth)
    np.testing.assert_allclose(centre(f)[3], 1 - T, rtol=exact_rtol(method))
    np.testing.assert_allclose(centre(f)[:3], T * bg, rtol=exact_rtol(method))


@pytest.mark.parametrize("method", SETTINGS)
@pytest.mark.parametrize("phase", [{"type": "isotropic"}, {"type": "hg", "g": 0.6}, {"type": "rayleigh"}])
def test_slab_single_scatter_lit_from_behind_camera(renderer, method, phase):
    # light travels +z like the eye ray; at depth t both paths have length t, so
    # L = albedo p(-1) E sigma_t int_0^d exp(-2 sigma_t t) dt = albedo p(-1) E (1 - exp(-2 sigma_t d)) / 2
    sigma_t, depth, E, albedo = 4.0, 1.0, 3.0, np.array([0.9, 0.6, 0.3])
    mat = Material(sigma_t=sigma_t, albedo=albedo, phase=phase)
    n = (8, 8, 256)  # sigma_t * h = 0.016
    scene = slab_scene(sigma_t, depth, mat, [DirectionalLight([0, 0, 1], [E] * 3)], n=n)
    f = renderer.render(scene, settings_for(method))
    p = Phase.from_spec(phase)(-1.0)
    expected = albedo * p * E * (1 - np.exp(-2 * sigma_t * depth)) / 2
    np.testing.assert_allclose(centre(f)[:3], expected, rtol=SLAB_SINGLE_SCATTER_RTOL)


@pytest.mark.parametrize("method", METHODS)
def test_zero_density_leaves_background(renderer, method):
    bg = np.array([0.3, 0.2, 0.1])
    vol = Volume(np.zeros((9, 10, 11), np.float32), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=50, emission=[5, 5, 5]))
    scene = Scene(Camera([0.3, 0.2, -4], [0, 0, 0], fov_y=40, width=17, height=13), [vol],
                  [DirectionalLight([0.2, -1, 0.3], [5, 5, 5]), PointLight([1, 1, -1], [9, 9, 9]),
                   AmbientLight([1, 1, 1])], background=bg)
    f = renderer.render(scene, settings_for(method))
    np.testing.assert_array_equal(f.rgba[..., 3], 0.0)
    np.testing.assert_allclose(f.rgba[..., :3], np.broadcast_to(bg, f.rgba[..., :3].shape), rtol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_emission_only_medium(renderer, method):
    # L = Le (1 - exp(-sigma_t d)) / sigma_t for a source Le per unit length at density 1
    sigma_t, depth, Le = 2.5, 0.8, np.array([1.0, 0.5, 0.25])
    mat = Material(sigma_t=sigma_t, albedo=0.0, emission=Le)
    f = renderer.render(slab_scene(sigma_t, depth, mat), settings_for(method))
    np.testing.assert_allclose(centre(f)[:3], Le * (1 - np.exp(-sigma_t * depth)) / sigma_t,
                               rtol=exact_rtol(method))


def test_additive_medium_adds_and_does_not_absorb(renderer):
    # blend "add" (eq. 12): emission Le * d is added in front of the background, alpha stays 0
    depth, Le, bg = 0.8, np.array([1.0, 0.5, 0.25]), np.array([0.1, 0.2, 0.3])
    mat = Material(sigma_t=2.5, albedo=0.0, emission=Le, blend="add")
    for method in METHODS:
        f = renderer.render(slab_scene(2.5, depth, mat, background=bg), settings_for(method))
        np.testing.assert_allclose(centre(f)[:3], Le * depth + bg, rtol=exact_rtol(method))
        assert centre(f)[3] == 0.0



def test_halving_the_raytrace_step_converges(renderer):
    vol = Volume(smooth_density((24, 24, 24), seed=2), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=6.0, albedo=0.9, phase={"type": "hg", "g": 0.3}))
    scene = Scene(Camera([0, 0.5, -4], [0, 0, 0], fov_y=35, width=24, height=24), [vol],
                  [DirectionalLight([0.5, -1, 0.4], [3, 3, 3])])
    imgs = [renderer.render(scene, RenderSettings(method="raytrace", step=s, shadow_step=s)).rgba[..., :3]
            for s in (2.0, 1.0, 0.5, 0.25, 0.125)]
    errs = [rrms(i, imgs[-1]) for i in imgs[:-1]]
    # each halving shrinks the error (second-order midpoint rule: about 4x)
    assert all(e1 < 0.6 * e0 for e0, e1 in zip(errs, errs[1:])), errs
    assert rrms(imgs[-2], imgs[-1]) < RAYTRACE_CONVERGED_RRMS
