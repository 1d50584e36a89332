"""Clouds through the renderer: the paper's method against the reference, and the
shadow attenuation curve."""
import numpy as np

from skyfire.phenomena import Cloud
from skyfire.render.metrics import relative_rms as rrms
from skyfire.render import Attenuation, Camera, DirectionalLight, Material, RenderSettings, Scene, Volume

from .tolerances import KERNEL_VS_REFERENCE_RTOL, THICK_CLOUD_RRMS, ZBUFFER_VS_RAYTRACE_RRMS



def tiny_cloud_scene(sigma_t=2.0, resolution=64, **material):
    cloud = Cloud(count=400, seed=5, bbox_min=(-1, 0, -1), bbox_max=(1, 1, 1), levels=3)
    vol = Volume(cloud.metaballs(resolution=resolution),
                 material=Material(sigma_t=sigma_t, albedo=0.9, phase={"type": "hg", "g": 0.4}, **material))
    cam = Camera([0.3, 0.8, -3.5], [0, 0.45, 0], fov_y=40, width=48, height=36)
    return Scene(cam, [vol], [DirectionalLight([0.5, -1, 0.3], [3, 3, 3])])


def zbuffer_error(renderer, scene, raytrace_density):
    """zbuffer's error against a converged raytrace of the particles themselves ("exact")
    or of the grid they are splatted into ("grid": the sweep and compositing alone)."""
    ref = renderer.render(scene, RenderSettings(method="raytrace", step=0.25, shadow_step=0.25,
                                                raytrace_density=raytrace_density)).rgba
    zb = renderer.render(scene, RenderSettings(pixels_per_voxel=0)).rgba
    assert ref[..., 3].max() > 0.5  # the cloud is in view
    return rrms(zb, ref)


def test_tiny_cloud_zbuffer_matches_raytrace(renderer):
    # densest voxel: optical depth sigma_t * rho_max * h = 2 * 4.7 * 2/64 = 0.3, the regime
    # of the core bound, against the grid; against the particles where the grid resolves
    # them (its smallest particles 4 voxels in radius at 160^3: 1.1 %; 1.6 at 64^3: 5.3 %)
    assert zbuffer_error(renderer, tiny_cloud_scene(), "grid") < ZBUFFER_VS_RAYTRACE_RRMS
    assert zbuffer_error(renderer, tiny_cloud_scene(resolution=160), "exact") < ZBUFFER_VS_RAYTRACE_RRMS


def test_zbuffer_converges_to_the_particles_with_resolution(renderer):
    # the grid reconstructs the particles trilinearly, second order in the voxel size:
    # doubling the resolution cuts the error against the particles to about a third
    # (5.3 % -> 1.6 %)
    coarse = zbuffer_error(renderer, tiny_cloud_scene(), "exact")
    fine = zbuffer_error(renderer, tiny_cloud_scene(resolution=128), "exact")
    assert fine < 0.4 * coarse, (coarse, fine)


def test_thick_cloud_error_is_bounded_and_shrinks_with_resolution(renderer):
    # optically thick voxels (depth ~2 at 48^3) are the sweep's weak spot: the error is
    # discretisation, so it stays bounded and doubling the resolution reduces it
    coarse = zbuffer_error(renderer, tiny_cloud_scene(sigma_t=12.0, resolution=48), "grid")
    fine = zbuffer_error(renderer, tiny_cloud_scene(sigma_t=12.0, resolution=96), "grid")
    assert coarse < THICK_CLOUD_RRMS and fine < 0.6 * coarse, (coarse, fine)


def test_identity_attenuation_is_the_physical_result(renderer):
    # the default curve is the identity: the same image as with it spelled out, and that
    # image is the physical one: it matches the reference's shadow rays, which integrate
    # sigma_t * density toward the light, within the thick-voxel bound
    thick = dict(sigma_t=12.0, resolution=48)  # self-shadowing matters
    plain = renderer.render(tiny_cloud_scene(**thick), RenderSettings(pixels_per_voxel=0)).rgba
    scene = tiny_cloud_scene(**thick, attenuation=Attenuation(scale=1.0, exponent=1.0))
    identity = renderer.render(scene, RenderSettings(pixels_per_voxel=0)).rgba
    np.testing.assert_array_equal(identity, plain)
    assert zbuffer_error(renderer, scene, "grid") < THICK_CLOUD_RRMS
    # a softer curve lets more light in (brighter scattering) but the eye sees the same
    # extinction: alpha is unchanged
    soft = renderer.render(tiny_cloud_scene(**thick, attenuation=Attenuation(scale=0.3, exponent=0.8)),
                           RenderSettings(pixels_per_voxel=0)).rgba
    np.testing.assert_allclose(soft[..., 3], plain[..., 3], rtol=KERNEL_VS_REFERENCE_RTOL, atol=1e-6)
    assert soft[..., :3].sum() > 1.2 * plain[..., :3].sum()


def test_a_still_cloud_keeps_its_texture_and_a_changed_one_is_built_again(renderer):
    import dataclasses
    scene = tiny_cloud_scene()
    provider = scene.volumes[0].provider
    first = renderer.render(scene)
    again = renderer.render(scene)
    assert again.metadata["textures_kept"] == 1
    np.testing.assert_array_equal(again.rgba, first.rgba)
    # raytrace of the particles builds no grid and leaves the kept one for the next frame
    renderer.render(scene, RenderSettings(method="raytrace"))
    after = renderer.render(scene)
    assert after.metadata["textures_kept"] == 1
    np.testing.assert_array_equal(after.rgba, first.rgba)
    # particles changed in place make a new key: the grid is built again (a kept one would
    # leave the image as it was)
    provider.particles[:, 0] += 0.1
    moved = renderer.render(scene)
    assert moved.metadata["textures_kept"] == 0
    assert np.abs(moved.rgba - first.rgba).max() > 0.05
    # the box moved, the particles not: built again; and back in the first box, again
    vol = scene.volumes[0]
    shifted = dataclasses.replace(scene, volumes=[dataclasses.replace(vol, bbox_min=vol.bbox_min + 0.05,
                                                                       bbox_max=vol.bbox_max + 0.05)])
    assert renderer.render(shifted).metadata["textures_kept"] == 0
    back = renderer.render(scene)
    assert back.metadata["textures_kept"] == 0
    np.testing.assert_array_equal(back.rgba, moved.rgba)
    renderer.keep_unchanged = False
    try:
        frames = [renderer.render(scene) for _ in range(2)]
    finally:
        renderer.keep_unchanged = True
    assert [f.metadata["textures_kept"] for f in frames] == [0, 0]


def test_the_sweep_is_kept_while_its_inputs_are_and_only_then(renderer):
    import dataclasses
    scene = tiny_cloud_scene()
    cam, (sun,) = scene.camera, scene.lights
    moved = dataclasses.replace(scene, camera=dataclasses.replace(cam, position=cam.position + [0.4, 0.1, 0.0]))
    turned = dataclasses.replace(scene, lights=[dataclasses.replace(sun, direction=sun.direction + [0.3, 0, 0])])
    voxel, spaced = RenderSettings(shading="voxel"), RenderSettings(shadow_spacing=2)
    # (scene, settings, whether the sweep's last result still holds)
    frames = [(scene, RenderSettings(), False), (moved, RenderSettings(), True),  # shading per ray: no eye
              (turned, RenderSettings(), False), (turned, spaced, False), (turned, spaced, True),
              (turned, voxel, False), (moved, voxel, False), (moved, voxel, True),
              (scene, voxel, False),  # shading per voxel: the eye counts
              (scene, RenderSettings(), False)]
    renderer.render(scene, voxel)  # a different last result to start from
    kept = [renderer.render(s, settings) for s, settings, _ in frames]
    renderer.keep_unchanged = False
    try:
        fresh = [renderer.render(s, settings) for s, settings, _ in frames]
    finally:
        renderer.keep_unchanged = True
    assert [f.metadata["shadows_kept"] for f in kept] == [k for _, _, k in frames]
    assert all(f.metadata["textures_kept"] == 1 for f in kept[1:])
    assert not any(f.metadata["shadows_kept"] for f in fresh)
    for a, b in zip(kept, fresh):
        np.testing.assert_array_equal(a.rgba, b.rgba)
