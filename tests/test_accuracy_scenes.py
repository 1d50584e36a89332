"""zbuffer at its default settings against a converged raytrace (steps of half a voxel,
tolerances.DEFAULT_SETTINGS_RRMS): several boxes, every kind of light and material, both
compositors, grids finer than the pixels. Each scene's background is black, so every
pixel's error is the medium's."""
import dataclasses

import numpy as np
import pytest

from skyfire.render import (AmbientLight, Attenuation, Camera, DirectionalLight, Material, PointLight, RenderSettings,
                            Scene, Volume)
from skyfire.render.gpu_scene import pack_scene
from skyfire.render.metrics import relative_rms as rrms
from skyfire.render.sweep import sweep_groups

from .conftest import smooth_density
from .tolerances import DEFAULT_SETTINGS_RRMS, THIN_MEDIUM_RAYTRACE_RTOL

CAM = Camera([0.4, 0.5, -4], [0, 0, 0], fov_y=34, width=48, height=40)
SUN = DirectionalLight([0.5, -1, 0.3], [3, 3, 3])
LAMP = PointLight([1.6, 1.4, -1.6], [25, 25, 25])
CONVERGED = RenderSettings(method="raytrace", step=0.5, shadow_step=0.5)


def cloud(shape=(40, 40, 40), seed=11, **material):
    mat = dict(sigma_t=8.0, albedo=0.9, phase={"type": "hg", "g": 0.4})
    mat.update(material)
    return Volume(smooth_density(shape, seed=seed), [-1, -1, -1], [1, 1, 1], Material(**mat))


def error(renderer, scene, **settings) -> float:
    """zbuffer's relative RMS error against the converged raytrace (settings: zbuffer's,
    defaults otherwise)."""
    reference = renderer.render(scene, CONVERGED).rgba
    assert reference[..., 3].max() > 0.9  # the medium is in view, and dense
    return rrms(renderer.render(scene, RenderSettings(**settings)).rgba, reference)


def inner_box(**material):
    """A denser box of another resolution inside cloud()'s, rotated."""
    mat = dict(sigma_t=25.0, albedo=0.9, phase={"type": "hg", "g": 0.3})
    mat.update(material)
    return Volume(smooth_density((22, 26, 30), seed=12), [-0.55, -0.35, -0.45], [0.45, 0.55, 0.5], Material(**mat),
                  rotation=[20, 30, 10])


def thin_box():
    """A long thin tube (64 x 8 x 8 voxels) that crosses cloud()'s box and leaves it on both sides."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, k) for k in (8, 8, 64)], indexing="ij")
    tube = (np.exp(-(y ** 2 + z ** 2) / 0.35) * (1 - x ** 8)).astype(np.float32)
    return Volume(tube, [-1.7, -0.14, -0.14], [1.7, 0.14, 0.14], Material(sigma_t=20.0, albedo=0.9),
                  rotation=[10, 15, 25])


# Interpenetrating boxes: in the overlap every light ray is attenuated by every box it
# crosses there. Sweeping the boxes one after another (each seeing the others only through
# the global buffer at its faces) was 15 % and 10 % off on the first two.
OVERLAPS = {
    "inner-rotated-box-sun": lambda: Scene(CAM, [cloud(sigma_t=5.0), inner_box()], [SUN]),
    "inner-rotated-box-lamp": lambda: Scene(CAM, [cloud(sigma_t=5.0), inner_box()], [LAMP]),
    "inner-rotated-box-curves": lambda: Scene(CAM, [cloud(sigma_t=5.0, attenuation=Attenuation(0.7, 0.8)),
                                                    inner_box(attenuation=Attenuation(0.5, 0.6))], [SUN]),
    "thin-box-crossing": lambda: Scene(CAM, [cloud(sigma_t=5.0), thin_box()], [SUN]),
    "three-boxes-sun-and-lamp": lambda: Scene(CAM, [cloud(sigma_t=5.0), inner_box(), thin_box()], [SUN, LAMP]),
}


@pytest.mark.parametrize("case", OVERLAPS)
def test_interpenetrating_boxes(renderer, case):
    assert error(renderer, OVERLAPS[case]()) < DEFAULT_SETTINGS_RRMS


def test_boxes_apart_are_swept_in_the_order_the_light_meets_them(renderer):
    # a long slab above a small box, the sun slanting down past the slab's soft end onto the
    # box: the box's centre is nearer the light than the slab's, yet every ray crossing both
    # meets the slab first (the plane between them decides, not the centres)
    x = np.linspace(-1, 1, 121)
    end = np.clip((1 - np.abs(x)) / 0.3, 0, 1)
    slab = Volume(np.broadcast_to(0.8 * end ** 2 * (3 - 2 * end), (11, 9, 121)).astype(np.float32),
                  [-2.6, 0.5, -0.5], [5, 0.9, 0.5], Material(sigma_t=6.0))
    box = Volume(smooth_density((21, 23, 25), seed=3), [-1.1, -0.9, -0.5], [0.1, 0.1, 0.5],
                 Material(sigma_t=2.5, albedo=0.9))
    sun = DirectionalLight([1, -1, 0], [3, 3, 3])
    scene = Scene(Camera([-0.5, -0.4, -3.5], [-0.5, -0.4, 0], fov_y=20, width=32, height=32), [slab, box], [sun])
    packed = pack_scene(scene)
    assert box.center @ sun.direction < slab.center @ sun.direction
    assert sweep_groups(packed, packed.lights[0, 0]) == [[0], [1]]
    unshadowed = dataclasses.replace(scene, volumes=[dataclasses.replace(slab, material=Material(sigma_t=0.0)), box])
    lit, shadowed = (renderer.render(s, CONVERGED).rgba[..., :3].sum() for s in (unshadowed, scene))
    assert shadowed < 0.2 * lit  # the slab's shadow takes most of the box's light
    reference = renderer.render(scene, CONVERGED).rgba
    assert rrms(renderer.render(scene).rgba, reference) < DEFAULT_SETTINGS_RRMS


def test_sweep_groups():
    # boxes sharing volume go together, whatever their order; apart they go in light order
    a = Volume(np.ones((3, 3, 3), np.float32), [-1, -1, -1], [1, 1, 1])
    inside = Volume(np.ones((2, 2, 2), np.float32), [-0.2, -0.2, -0.2], [0.2, 0.2, 0.2], rotation=[30, 40, 50])
    above = Volume(np.ones((2, 2, 2), np.float32), [-1, 1.5, -1], [1, 2, 1])
    touching = Volume(np.ones((2, 2, 2), np.float32), [1, -1, -1], [2, 1, 1])  # shares a face with a only
    glow = Volume(np.ones((2, 2, 2), np.float32), [0.5, 0.5, 0.5], [3, 1.2, 3], Material(emission=1.0, blend="add"))
    down = np.array([0, -1, 0, 0], np.float32)
    cam = CAM

    def groups(vols, light):
        return sweep_groups(pack_scene(Scene(cam, vols, [])), light)

    assert groups([above, a, inside], down) == [[0], [1, 2]]
    assert groups([inside, a, above], -down) == [[0, 1], [2]]
    # a long box above a small one, the light slanting down: the long one's centre is
    # farther along the light, but the plane between them puts it first
    long = Volume(np.ones((2, 2, 2), np.float32), [-1, 1.5, -1], [9, 2, 1])
    small = Volume(np.ones((2, 2, 2), np.float32), [-1, -1, -1], [0, 0, 0])
    assert groups([small, long], np.array([0.7, -0.7, 0, 0], np.float32)) == [[1], [0]]
    assert groups([a, touching], np.array([1, 0, 0, 0], np.float32)) == [[0], [1]]
    assert groups([touching, a], np.array([1, 0, 0, 0], np.float32)) == [[1], [0]]
    # a point light between two boxes: neither shadows the other; below both, the lower first
    assert groups([above, a], np.array([0, 1.2, 0, 1], np.float32)) == [[1], [0]]  # by distance
    assert groups([above, a], np.array([0, -3, 0, 1], np.float32)) == [[1], [0]]
    assert groups([above, a], np.array([0, 5, 0, 1], np.float32)) == [[0], [1]]
    # a box that does not shadow joins one it overlaps (it needs that one's shadow inside it)
    assert groups([a, glow, above], down) == [[2], [0, 1]]


# Lights and materials on one cloud (composited by slices, as the defaults choose for one
# volume seen from outside; shaded per voxel where more than one sun or surface terms need it)
LIGHTING = {
    # irradiance intensity / d^2 from 2 to 8 across the cloud, the near side optically deep
    "point-light-outside-dense": lambda: Scene(CAM, [cloud(sigma_t=20.0)], [LAMP]),
    "sun-and-two-coloured-lamps": lambda: Scene(CAM, [cloud()], [
        DirectionalLight([0.3, -1, 0.5], [2.0, 1.8, 1.5]), PointLight([1.5, 1.2, -1.8], [14, 5, 2]),
        PointLight([-1.8, -0.5, -1.4], [2, 5, 14])]),
    "ambient-and-sun": lambda: Scene(CAM, [cloud()], [SUN, AmbientLight([0.3, 0.35, 0.5])]),
    "surface-terms": lambda: Scene(CAM, [cloud(Kd=0.6, Ks=0.4, Shi=8.0)], [SUN]),
    # the curve on the sweep's shadows and on raytrace's shadow rays alike
    "attenuation-curve": lambda: Scene(CAM, [cloud(sigma_t=12.0, attenuation=Attenuation(scale=0.6, exponent=0.7))],
                                       [SUN]),
}


@pytest.mark.parametrize("case", LIGHTING)
def test_lights_and_materials(renderer, case):
    scene = LIGHTING[case]()
    frame = renderer.render(scene)
    assert frame.metadata["composite"] == "slices"
    assert error(renderer, scene) < DEFAULT_SETTINGS_RRMS


def test_ray_compositor_on_a_scene_slices_could_do(renderer):
    scene = Scene(CAM, [cloud()], [SUN, AmbientLight([0.3, 0.35, 0.5])])
    assert renderer.render(scene).metadata["composite"] == "slices"
    assert renderer.render(scene, RenderSettings(composite="rays")).metadata["composite"] == "rays"
    assert error(renderer, scene, composite="rays") < DEFAULT_SETTINGS_RRMS


def test_point_light_irradiance_falls_as_the_inverse_square_on_a_thin_medium(renderer):
    # a homogeneous slab so thin (optical depth under 1e-3 along any path) that radiance is
    # single scattering without attenuation: along a ray whose closest approach to the lamp
    # is b, at parameter tc, L = albedo sigma_t p I / b [atan((t1 - tc) / b) - atan((t0 - tc) / b)]
    # over its span [t0, t1] in the slab (isotropic phase p = 1 / 4 pi)
    sigma_t, albedo, intensity = 1e-3, 0.8, np.array([20.0, 10.0, 5.0])
    lamp = np.array([0.3, 0.2, -0.35])
    slab = Volume(np.ones((16, 32, 32), np.float32), [-1, -1, 0], [1, 1, 0.5],
                  Material(sigma_t=sigma_t, albedo=albedo, phase={"type": "isotropic"}))
    cam = Camera([0, 0, -3], [0, 0, 0], fov_y=30, width=24, height=24)
    scene = Scene(cam, [slab], [PointLight(lamp, intensity)])
    y, x = np.mgrid[0:24, 0:24] + 0.5
    o, d = cam.rays(x.ravel(), y.ravel())
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        near, far = (np.array(slab.bbox_min) - o) / d, (np.array(slab.bbox_max) - o) / d
    t0 = np.minimum(near, far).max(1)
    t1 = np.maximum(near, far).min(1)
    tc = ((lamp - o) * d).sum(1)
    b = np.linalg.norm(o + d * tc[:, None] - lamp, axis=1)
    span = np.where(t1 > t0, (np.arctan((t1 - tc) / b) - np.arctan((t0 - tc) / b)) / b, 0.0)
    expected = (albedo * sigma_t / (4 * np.pi) * span[:, None] * intensity).reshape(24, 24, 3)
    nearest = np.linalg.norm(o + d * np.clip(tc, t0, t1)[:, None] - lamp, axis=1)
    assert (t1 > t0).all() and nearest.min() > 0.34  # every pixel's ray crosses the slab, 0.35 from the lamp
    # the closed form's neglected attenuation: under the largest optical depth, 1e-3
    traced = renderer.render(scene, CONVERGED).rgba[..., :3]
    np.testing.assert_allclose(traced, expected, rtol=THIN_MEDIUM_RAYTRACE_RTOL)
    assert rrms(renderer.render(scene).rgba, expected) < DEFAULT_SETTINGS_RRMS


@pytest.mark.parametrize("width", [24, 32, 48])
def test_dense_backlit_cloud_on_a_grid_finer_than_the_pixels(renderer, width):
    # the sun behind the cloud, toward the camera: strong forward scattering (g = 0.8) lights
    # a thin bright rim along the silhouette, thinner than the pixels (voxels 0.17 to 0.35
    # pixels across): compositing as coarse as the pixels lost 2.8 % (48 wide) to 11 % (24)
    vol = cloud(shape=(96, 96, 96), seed=3, sigma_t=25.0, phase={"type": "hg", "g": 0.8})
    cam = Camera([0.2, 0.3, -5.5], [0, 0, 0], fov_y=30, width=width, height=width * 5 // 6)
    scene = Scene(cam, [vol], [DirectionalLight([-0.15, -0.25, -1], [3, 3, 3])])
    pixel = 2 * np.tan(np.radians(cam.fov_y / 2)) / cam.height  # radians
    assert vol.voxel_size.max() / vol.distance(cam.position) < 0.75 * pixel
    assert renderer.render(scene).metadata["composite"] == "slices"
    assert error(renderer, scene) < DEFAULT_SETTINGS_RRMS
