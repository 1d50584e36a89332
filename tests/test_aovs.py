"""The frame's AOV layers (Frame.aovs): each against what it means, in every compositor and
raytrace: the scattered light is what the scene shows without emission, the emitted light
what it shows without lights, the depth where a slab's opacity passes 0.5."""
import dataclasses

import numpy as np
import pytest

from skyfire.render import AmbientLight, Camera, Material, RenderSettings, Scene, Volume

from .test_medium import CAM, SUN, WAYS, fire, glowing

WAYS = {**WAYS, "rays, warped": RenderSettings(composite="rays", pixels_per_voxel=0.5),
        "slices, warped": RenderSettings(composite="slices", pixels_per_voxel=0.5)}
BACKGROUND = [0.2, 0.3, 0.5]


def scenes():
    """A fire (scattering soot that emits) under a sun and sky light, and with a glow."""
    lights = [SUN, AmbientLight([0.1, 0.12, 0.2])]
    return {"fire": Scene(CAM, [fire()], lights, background=BACKGROUND),
            "fire and glow": Scene(CAM, [fire(), glowing()], lights, background=BACKGROUND)}


def cases():
    for name in ("fire", "fire and glow"):
        for way in WAYS:
            if not (way.startswith("slices") and name != "fire"):
                yield name, way


@pytest.mark.parametrize("name, way", list(cases()))
def test_layers_mean_what_they_say(renderer, name, way):
    scene, settings = scenes()[name], WAYS[way]
    frame = renderer.render(scene, settings, aovs=True)
    a = frame.aovs
    assert set(a) == {"scatter", "emission", "transmittance", "depth"}
    # asking for the layers changes nothing of the beauty
    np.testing.assert_allclose(frame.rgba, renderer.render(scene, settings).rgba, rtol=1e-6, atol=1e-6)
    # the beauty is their sum over the background, alpha the opacity
    rgb = a["scatter"] + a["emission"] + np.float32(BACKGROUND) * a["transmittance"]
    np.testing.assert_allclose(frame.rgba[..., :3], rgb, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(frame.rgba[..., 3:], 1 - a["transmittance"], atol=1e-6)
    # emission: the scene without lights or background shows only what it emits
    dark = renderer.render(dataclasses.replace(scene, lights=[], background=np.zeros(3)), settings).rgba
    assert a["emission"].max() > 0.2
    np.testing.assert_allclose(a["emission"], dark[..., :3], rtol=1e-4, atol=1e-5 * a["emission"].max())
    # scatter: the scene without emission shows only what its volumes scatter
    quiet = [dataclasses.replace(v, material=dataclasses.replace(v.material, emission=None)) for v in scene.volumes]
    lit = renderer.render(dataclasses.replace(scene, volumes=quiet, background=np.zeros(3)), settings).rgba
    assert a["scatter"].max() > 0.05
    np.testing.assert_allclose(a["scatter"], lit[..., :3], rtol=1e-4, atol=1e-5 * a["scatter"].max())


@pytest.mark.parametrize("way", list(WAYS))
def test_depth_of_a_slab(renderer, way):
    # a homogeneous block from z = -1 to 1 seen along z from z = -6: the central rays' opacity
    # passes 0.5 ln(2) / sigma past the face; rays past the block never do (infinity)
    sigma = 1.3
    vol = Volume(np.ones((6, 7, 8), np.float32), [-1, -1, -1], [1, 1, 1], Material(sigma_t=sigma, albedo=0.5))
    cam = Camera([0, 0, -6], [0, 0, 0], fov_y=30, width=24, height=20)
    frame = renderer.render(Scene(cam, [vol], [SUN]), WAYS[way], aovs=True)
    depth = frame.aovs["depth"][..., 0]
    centre = depth[9:11, 11:13]
    # the central pixels' rays are within 2 degrees of the axis: their face is 5 / cos away
    np.testing.assert_allclose(centre, 5.0 + np.log(2) / sigma, rtol=3e-3)
    assert np.isinf(depth[0, 0]) and np.isinf(depth[-1, -1])
    if "warped" not in way:
        # a pixel has depth exactly where its opacity passes 0.5 (warped from a coarser
        # composite, the opacity is blended across the silhouette and the depth is not)
        opacity = frame.rgba[..., 3]
        assert np.all(np.isfinite(depth[opacity > 0.5])) and np.all(np.isinf(depth[opacity < 0.5]))
