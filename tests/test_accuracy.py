"""The paper's method against the brute-force reference it replaces."""
from skyfire.render.metrics import relative_rms as rrms
from skyfire.render import Camera, DirectionalLight, Material, RenderSettings, Scene, Volume

from .conftest import smooth_density
from .tolerances import RAYTRACE_CONVERGED_RRMS, ZBUFFER_VS_RAYTRACE_RRMS



def test_zbuffer_matches_converged_raytrace(renderer):
    vol = Volume(smooth_density((48, 48, 48), seed=4), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=8.0, albedo=0.9, phase={"type": "hg", "g": 0.3}))
    scene = Scene(Camera([0.4, 0.6, -4], [0, 0, 0], fov_y=32, width=40, height=40), [vol],
                  [DirectionalLight([0.6, -1, 0.3], [3, 3, 3])])
    fine = renderer.render(scene, RenderSettings(method="raytrace", step=0.25, shadow_step=0.25)).rgba
    finer = renderer.render(scene, RenderSettings(method="raytrace", step=0.125, shadow_step=0.125)).rgba
    assert rrms(fine[..., :3], finer[..., :3]) < RAYTRACE_CONVERGED_RRMS
    for spacing in (1, 2):  # light rays a voxel apart and two (the smooth volume loses nothing)
        zb = renderer.render(scene, RenderSettings(method="zbuffer", pixels_per_voxel=0,
                                                   shadow_spacing=spacing)).rgba
        err = rrms(zb[..., :3], finer[..., :3])
        assert err < ZBUFFER_VS_RAYTRACE_RRMS, (spacing, err)
    # and the method is not trivially right: without self-shadowing the error is large
    unshadowed = Scene(scene.camera, [vol], scene.lights)
    unshadowed.volumes[0].material.attenuation.scale = 0.0
    flat = renderer.render(unshadowed, RenderSettings(pixels_per_voxel=0)).rgba
    assert rrms(flat[..., :3], finer[..., :3]) > 10 * ZBUFFER_VS_RAYTRACE_RRMS
