"""zbuffer at its default settings against a converged raytrace (steps of half a voxel,
tolerances.DEFAULT_SETTINGS_RRMS): several boxes, every kind of light and material, both
compositors, grids finer than the pixels. Each scene's background is black, so every
pixel's error is the medium's."""
import dataclasses

import numpy as np
import pytest

from skyfire.render import Attenuation, Camera, DirectionalLight, Material, PointLight, RenderSettings, Scene, Volume
from skyfire.render.gpu_scene import pack_scene
from skyfire.render.metrics import relative_rms as rrms
from skyfire.render.sweep import sweep_groups

from .conftest import smooth_density
from .tolerances import DEFAULT_SETTINGS_RRMS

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
