"""Every kernel against its NumPy twin (render/reference.py) on odd sizes."""
import numpy as np
import pytest

from skyfire.render import (AmbientLight, Attenuation, Camera, DirectionalLight, Material, PointLight,
                            RenderSettings, Scene, Volume)
from skyfire.render import reference as ref
from skyfire.render.metrics import relative_rms as rrms
from skyfire.render.gpu_scene import pack_scene

from .conftest import smooth_density
from .tolerances import KERNEL_VS_REFERENCE_ATOL, KERNEL_VS_REFERENCE_RTOL, SHADING_PER_RAY_VS_VOXEL_RRMS

CAM = Camera([0.5, 0.3, -5], [0, 0, 0], fov_y=35, width=23, height=19)


def cloud(**kw):
    mat = dict(sigma_t=6.0, albedo=[0.9, 0.8, 0.7], phase={"type": "hg", "g": 0.4})
    mat.update(kw)
    return Volume(smooth_density((29, 41, 37)), [-1, -1.1, -0.8], [1, 1.1, 0.8], Material(**mat), name="cloud")


def glow():
    return Volume(smooth_density((11, 9, 15), seed=5), [-1.5, 0.5, -1.0], [-0.5, 1.5, 0.2],
                  Material(sigma_t=1.0, emission=[2, 1, 0.5], blend="add"), name="glow")


def tilted(**kw):
    # overlaps the cloud's box, rotated, scattering and emitting
    mat = dict(sigma_t=4.0, albedo=0.9, emission=[0.5, 0.2, 0.1], phase={"type": "rayleigh"})
    mat.update(kw)
    return Volume(smooth_density((13, 17, 19), seed=3), [0.2, -0.5, -0.5], [1.4, 0.7, 0.9],
                  Material(**mat), rotation=[10, 20, 30], name="tilted")


def wedge(**kw):
    # a third box through the cloud's and the tilted one's, rotated otherwise
    mat = dict(sigma_t=5.0, albedo=0.8, phase={"type": "hg", "g": -0.2}, attenuation=Attenuation(0.8, 1.3))
    mat.update(kw)
    return Volume(smooth_density((7, 9, 11), seed=9), [-0.6, -0.8, -0.3], [0.7, 0.3, 0.6], Material(**mat),
                  rotation=[-20, 10, 40], name="wedge")


def sparse():
    # density only in a few bricks: empty-space skipping must change nothing
    d = smooth_density((29, 41, 37), seed=7)
    return Volume(np.where(d > 0.6, d - 0.6, 0).astype(np.float32), [-1, -1.1, -0.8], [1, 1.1, 0.8],
                  Material(sigma_t=30.0, albedo=0.8), name="sparse")


def particles(**kw):
    # metaball particles from a fifth of a voxel to a third of the box, with noise, in a
    # rotated box of odd sizes: raytrace samples the particles themselves
    from .test_splat import HI, LO, balls, mixed_particles
    mat = dict(sigma_t=1.5, albedo=0.9, phase={"type": "hg", "g": 0.3})
    mat.update(kw)
    grid = balls(mixed_particles(60, seed=3), 0.3)
    return Volume(grid, LO, HI, Material(**mat), rotation=[15, -25, 35], name="particles")


SUN = DirectionalLight([0.3, -1, 0.5], [3, 3, 3])
LAMP = PointLight([2.5, 2, -1], [20, 20, 20])
MIX = {"type": "mix", "lobes": [{"type": "hg", "g": 0.8, "weight": 0.7},
                                {"type": "cornette_shanks", "g": -0.2, "weight": 0.3}]}
# more than two lobes: the shading passes' MAX_LOBES variant (MIX: the two-lobe one)
MIX3 = {"type": "mix", "lobes": [*MIX["lobes"], {"type": "rayleigh", "weight": 0.2}]}
# Between them the cases run every kernel variant of the sweep (kernels/sweep.cl): slices
# per light kind with and without an attenuation curve, shading passes for the first and a
# later light, one or several phase lobes, with and without surface terms.
CASES = {
    "oblique-sun": ([cloud()], [SUN]),
    "grazing-sun": ([cloud()], [DirectionalLight([1, -0.05, 0.02], [2, 2, 2])]),
    "point-outside": ([cloud()], [LAMP]),
    "point-inside": ([cloud()], [PointLight([0.1, -0.2, 0.05], [2, 2, 2])]),
    "several-lights": ([cloud()], [SUN, PointLight([-2, 1.5, -2], [15, 5, 5]),
                                   DirectionalLight([-1, -0.2, 0.1], [1, 0.5, 0.2]), AmbientLight([0.1, 0.1, 0.2])]),
    "overlap-over-add": ([cloud(), tilted(), glow()], [SUN, LAMP]),
    # three boxes sharing volume, each taking two others' shadows (sweep.cl, sweep_partner)
    "three-overlapping-curves": ([cloud(attenuation=Attenuation(scale=0.5, exponent=0.7)), tilted(), wedge()],
                                 [LAMP, SUN]),
    # a sparse box in a group: its partner passes cover only its occupied bricks; a lamp
    # inside one member of a group (every voxel of the other may be shadowed by it)
    "sparse-overlapping-lamp-inside": ([sparse(), tilted()], [PointLight([0.5, 0.1, 0.2], [3, 3, 3]), SUN]),
    # boxes apart, in light order by the plane between them, not by their centres
    "apart-out-of-centre-order": ([Volume(smooth_density((5, 7, 33), seed=2) + 0.3, [-2, 1.15, -0.5], [5, 1.5, 0.5],
                                          Material(sigma_t=4.0), name="slab"), cloud()],
                                  [DirectionalLight([1, -1, 0.1], [3, 3, 3])]),
    "sparse-skipping": ([sparse(), glow()], [SUN]),
    # swept along x (on the copy with y fastest), empty bricks skipped there too
    "sparse-grazing-sun": ([sparse()], [DirectionalLight([1, -0.05, 0.02], [2, 2, 2])]),
    # a sparse volume alone: shaded brick by brick (sweep.py, SPARSE_OCCUPANCY), two lights
    "sparse-bricks-two-lights": ([sparse()], [SUN, LAMP]),
    "surface-terms": ([cloud(Kd=0.5, Ks=0.3, Shi=8.0)], [SUN]),
    "attenuation-curve": ([cloud(attenuation=Attenuation(scale=0.5, exponent=0.7))], [SUN]),
    "mixed-phase": ([cloud(phase=MIX)], [SUN, LAMP]),
    "surface-curve-lobes": ([cloud(Kd=0.5, Ks=0.3, Shi=8.0, attenuation=Attenuation(scale=0.5, exponent=0.7)),
                             tilted(Kd=0.4, Ks=0.2, Shi=4.0, phase=MIX3)], [LAMP, SUN]),
    "particles-over-grid": ([particles(Kd=0.4, Ks=0.2, Shi=4.0), tilted()], [SUN, LAMP]),
}


def close(actual, expected):
    np.testing.assert_allclose(actual, expected, rtol=KERNEL_VS_REFERENCE_RTOL,
                               atol=KERNEL_VS_REFERENCE_ATOL * np.abs(expected).max())


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("method", ["zbuffer", "raytrace"])
def test_kernel_matches_reference(renderer, case, method):
    vols, lights = CASES[case]
    scene = Scene(CAM, vols, lights, background=[0.05, 0.1, 0.2])
    settings = RenderSettings(method=method, pixels_per_voxel=0)
    f = renderer.render(scene, settings)
    packed = pack_scene(scene)
    expected = ref.zbuffer_reference(packed, settings) if method == "zbuffer" else ref.raytrace_reference(packed, settings)
    assert np.abs(expected[..., 3]).max() > 0.5  # the case really puts a volume in view
    close(f.rgba, expected)


def test_raytrace_of_particles_samples_them_not_their_grid(renderer):
    # a particle a third of a voxel across, between voxel centres: its grid is all zeros,
    # so "zbuffer" and raytrace of the grid see nothing, while the exact raytrace sees it
    # (as its twin does); with raytrace_density "grid" the particle scene renders as the
    # grid splatted from it
    from .test_splat import balls
    tile = np.zeros((2, 2, 2), np.float32)
    lone = balls([[0.05, 0.05, 0.05, 0.03, 400.0]], 0.0, tile=tile, shape=(10, 10, 10), noise=np.zeros((3, 4)))
    vol = Volume(lone, [-1, -1, -1], [1, 1, 1], Material(sigma_t=4.0, albedo=0.9))
    assert not vol.density_array().any()
    scene = Scene(Camera([0.05, 0.05, -3], [0.05, 0.05, 0], fov_y=4, width=9, height=7), [vol], [SUN])
    exact = RenderSettings(method="raytrace", step=0.1, shadow_step=0.1)
    f = renderer.render(scene, exact)
    assert f.rgba[..., 3].max() > 0.2
    close(f.rgba, ref.raytrace_reference(pack_scene(scene), exact))
    for settings in (RenderSettings(method="raytrace", raytrace_density="grid"), RenderSettings()):
        assert renderer.render(scene, settings).rgba[..., 3].max() == 0.0

    vols, lights = CASES["particles-over-grid"]
    as_grid = [Volume(v.density_array(), v.bbox_min, v.bbox_max, v.material, v.rotation) for v in vols]
    grid = RenderSettings(method="raytrace", raytrace_density="grid")
    close(renderer.render(Scene(CAM, vols, lights), grid).rgba, renderer.render(Scene(CAM, as_grid, lights), grid).rgba)


@pytest.mark.parametrize("case", ["oblique-sun", "grazing-sun", "sparse-grazing-sun"])
def test_directional_sweep_in_short_runs_matches_reference(renderer, case, monkeypatch):
    # large grids are swept in runs of slices (sweep.py, RUN_BYTES), the rays' state kept
    # between runs and each run launching only the rays on the plane during it; runs of 2
    # slices here, so rays enter and leave the plane from run to run
    from skyfire.render import sweep
    monkeypatch.setattr(sweep, "RUN_BYTES", 12_000)
    vols, lights = CASES[case]
    scene = Scene(CAM, vols, lights, background=[0.05, 0.1, 0.2])
    settings = RenderSettings(pixels_per_voxel=0)
    close(renderer.render(scene, settings).rgba, ref.zbuffer_reference(pack_scene(scene), settings))


# Between them: both kernels of rays 2 voxels apart, with the attenuation curve, with the
# global buffer (several volumes), on the copy swept along x, and with empty bricks skipped.
SPACED_CASES = ["oblique-sun", "grazing-sun", "sparse-grazing-sun", "overlap-over-add", "attenuation-curve",
                "several-lights"]


@pytest.mark.parametrize("case", SPACED_CASES + ["oblique-sun short runs", "sparse-grazing-sun short runs"])
def test_light_rays_two_voxels_apart_match_reference(renderer, case, monkeypatch):
    if case.endswith("short runs"):
        from skyfire.render import sweep
        monkeypatch.setattr(sweep, "RUN_BYTES", 12_000)  # as test_directional_sweep_in_short_runs...
    vols, lights = CASES[case.removesuffix(" short runs")]
    scene = Scene(CAM, vols, lights, background=[0.05, 0.1, 0.2])
    spaced = RenderSettings(pixels_per_voxel=0, shadow_spacing=2)
    expected = ref.zbuffer_reference(pack_scene(scene), spaced)
    close(renderer.render(scene, spaced).rgba, expected)
    # the spacing shows: rays a voxel apart give another image, beyond the tolerance
    every_voxel = ref.zbuffer_reference(pack_scene(scene), RenderSettings(pixels_per_voxel=0))
    assert np.abs(every_voxel - expected).max() > 20 * KERNEL_VS_REFERENCE_ATOL * np.abs(expected).max()


@pytest.mark.parametrize("shape", [(1, 16, 16), (2, 16, 16), (16, 1, 16)])
@pytest.mark.parametrize("spacing", [1, 2])
def test_thin_grids_match_reference(renderer, shape, spacing):
    # one or two voxels across the sweep's plane, and a sun whose rays move 5/16 of a voxel
    # a slice along it: on some slices a row of rays lies on the half-voxel margin of a face,
    # where kernel and twin must take the same rays into the box (a ray carries that in
    # its depth through every later slice)
    d = np.random.default_rng(1).uniform(0, 1, shape).astype(np.float32)
    scene = Scene(CAM, [Volume(d, [-1, -1, -1], [1, 1, 1], Material(sigma_t=3.0, albedo=0.9))],
                  [DirectionalLight([0.1, 0.2, 1], [3, 3, 3])])
    settings = RenderSettings(pixels_per_voxel=0, composite="rays", shadow_spacing=spacing)
    close(renderer.render(scene, settings).rgba, ref.zbuffer_reference(pack_scene(scene), settings))


def random_scene(seed: int) -> Scene:
    """A seeded scene of the shapes no hand-made case has: 1 to 11 voxels per axis (often 1
    or 2), boxes of any proportions, some rotated, sparse or empty grids, curves, one or two
    suns (some along axes) or lamps, the camera outside or (odd seeds) inside, with a second
    box."""
    rng = np.random.default_rng(seed)
    shape = tuple(int(x) for x in rng.choice([1, 2, 3, 5, 8, 11], 3))
    d = rng.uniform(0, 1, shape) * (rng.uniform() < 0.8)
    if rng.uniform() < 0.3:
        d = np.where(d > 0.6, d, 0)
    att = Attenuation(scale=rng.uniform(0.3, 1), exponent=rng.uniform(0.5, 1.5)) if rng.uniform() < 0.3 else Attenuation()
    mat = Material(sigma_t=rng.uniform(0.5, 8), albedo=rng.uniform(0.3, 1), attenuation=att,
                   phase={"type": "hg", "g": rng.uniform(-0.5, 0.8)})
    rotation = rng.uniform(-40, 40, 3) if rng.uniform() < 0.3 else None
    vols = [Volume(d.astype(np.float32), rng.uniform(-1.2, -0.3, 3), rng.uniform(0.3, 1.2, 3), mat, rotation=rotation)]
    lights = []
    for _ in range(rng.integers(1, 3)):
        if rng.uniform() < 0.5:
            direction = rng.normal(size=3)
            direction = np.round(direction) if rng.uniform() < 0.3 and np.abs(np.round(direction)).sum() else direction
            lights.append(DirectionalLight(direction, [3, 3, 3]))
        else:
            lights.append(PointLight(rng.uniform(-3, 3, 3), [20, 20, 20]))
    if seed % 2:
        position = rng.uniform(-0.2, 0.2, 3)
        vols.append(Volume(smooth_density((5, 7, 6), seed=seed), [-0.5, -0.2, -0.6], [0.9, 1.1, 0.4],
                           Material(sigma_t=2.0, albedo=0.8, emission=[0.3, 0.1, 0.0]), rotation=[10, 20, 30]))
    else:
        position = rng.normal(size=3)
        position *= rng.uniform(3, 5) / np.linalg.norm(position)
    return Scene(Camera(position, [0, 0, 0], fov_y=35, width=11, height=9), vols, lights, background=[0.05, 0.1, 0.2])


@pytest.mark.parametrize("seed", range(16))
def test_random_scenes_match_reference(renderer, seed):
    scene = random_scene(seed)
    spacing = 1 + seed % 4 // 2
    for settings in (RenderSettings(pixels_per_voxel=0, shadow_spacing=spacing),
                     RenderSettings(pixels_per_voxel=0, composite="rays"), RenderSettings(method="raytrace")):
        packed = pack_scene(scene)
        expected = (ref.zbuffer_reference(packed, settings) if settings.method == "zbuffer"
                    else ref.raytrace_reference(packed, settings))
        close(renderer.render(scene, settings).rgba, expected)


def test_rays_across_a_whole_box_take_the_references_steps(renderer):
    # a sun straight down an axis-aligned box: every shadow ray from the box below crosses
    # it in exactly 9 voxels, a count float32 rounds either way (found by fuzzing:
    # 9 or 10 midpoint steps, 6e-4 apart); the camera looks straight along the y axis too
    above = Volume(smooth_density((7, 9, 8), seed=3), [-0.8, 0.1, -0.7], [0.6, 1.0, 0.7], Material(sigma_t=3.0))
    below = Volume(smooth_density((6, 5, 7), seed=4), [-0.6, -0.9, -0.5], [0.8, 0.0, 0.4], Material(sigma_t=2.0))
    for camera in (CAM, Camera([0.1, -4, 0.05], [0.1, 0, 0.05], up=[0, 0, 1], fov_y=35, width=23, height=19)):
        scene = Scene(camera, [above, below], [DirectionalLight([0, -1, 0], [3, 3, 3])], background=[0.05, 0.1, 0.2])
        settings = RenderSettings(method="raytrace")
        close(renderer.render(scene, settings).rgba, ref.raytrace_reference(pack_scene(scene), settings))


@pytest.mark.parametrize("composite", ["rays", "slices"])
def test_composite_warp_matches_reference(renderer, composite):
    # composite at fewer samples than pixels, then warp
    scene = Scene(Camera([0.2, 0.1, -6], [0, 0, 0], fov_y=30, width=61, height=47), [cloud()], [SUN])
    settings = RenderSettings(pixels_per_voxel=0.6, composite=composite)
    f = renderer.render(scene, settings)
    w, h = f.metadata["composite_resolution"]
    assert f.metadata["composite"] == composite and w < 61 and h < 47
    close(f.rgba, ref.zbuffer_reference(pack_scene(scene), settings))


# The slice compositor (shear-warp) from each side of the box: the principal axis and the
# direction of the planes change with the view, planes between voxel centres when step != 1.
SLICE_VIEWS = {
    "from-z": Camera([0.5, 0.3, -5], [0, 0, 0], fov_y=35, width=23, height=19),
    "from+x": Camera([5, 0.4, 0.3], [0, 0, 0], fov_y=35, width=23, height=19),
    "from-y": Camera([0.3, -5, 0.4], [0, 0, 0], up=[0, 0, 1], fov_y=35, width=23, height=19),
    "from+z-near-wide": Camera([0.2, 0.3, 2.5], [0, 0, 0], fov_y=60, width=29, height=23),
    "diagonal": Camera([3.0, 2.5, -3.2], [0, 0, 0], fov_y=40, width=23, height=19),
}
# rays to the box's far corners nearly parallel to every axis's planes: beyond MAX_SLICE_OBLIQUITY
GRAZING = Camera([0.1, 0.0, -0.82], [0, 0, 0], fov_y=100, width=9, height=7)


@pytest.mark.parametrize("view", SLICE_VIEWS)
@pytest.mark.parametrize("vol,settings", [
    (cloud, dict(composite="slices")),
    (tilted, dict(composite="slices", step=0.7, pixels_per_voxel=1.7)),
    (sparse, dict(composite="slices")),  # most rows and planes skipped as empty
], ids=["cloud-step1", "rotated-step0.7", "sparse"])
@pytest.mark.parametrize("lights,shading", [([SUN, LAMP], "voxel"), ([SUN, AmbientLight([0.2, 0.1, 0.1])], "ray")],
                         ids=["sun-lamp", "sun-shaded-per-ray"])
def test_slices_match_reference(renderer, view, vol, settings, lights, shading):
    scene = Scene(SLICE_VIEWS[view], [vol()], lights, background=[0.05, 0.1, 0.2])
    settings = RenderSettings(**settings, shading=shading)
    f = renderer.render(scene, settings)
    assert f.metadata["shading"] == shading
    expected = ref.zbuffer_reference(pack_scene(scene), settings)
    assert np.abs(expected[..., 3]).max() > 0.5
    close(f.rgba, expected)


@pytest.mark.parametrize("material", [dict(phase=MIX), dict(attenuation=Attenuation(scale=0.5, exponent=0.7)),
                                      dict(emission=[0.4, 0.2, 0.1], albedo=[0.5, 0.9, 0.7])],
                         ids=["mixed-phase", "attenuation-curve", "emission"])
def test_shading_per_ray_matches_reference_and_the_shading_pass(renderer, material):
    # the same light as shading every voxel, up to where the phase is taken (each voxel's
    # view direction interpolated, or each ray's exactly)
    # looking up into the light: the phase's forward peak changes fastest with direction
    scene = Scene(SLICE_VIEWS["from-y"], [cloud(**material)], [SUN], background=[0.05, 0.1, 0.2])
    per_ray = renderer.render(scene, RenderSettings(shading="ray"))
    close(per_ray.rgba, ref.zbuffer_reference(pack_scene(scene), RenderSettings(shading="ray")))
    per_voxel = renderer.render(scene, RenderSettings(shading="voxel")).rgba
    assert rrms(per_ray.rgba, per_voxel) < SHADING_PER_RAY_VS_VOXEL_RRMS


def test_sparse_records_follow_the_density_from_frame_to_frame(renderer):
    # a sparse volume's empty bricks are not shaded, and cleared only when they were not
    # already empty in the same layout last frame: moving the density must leave no trace
    first = sparse()
    moved = Volume(np.roll(first.channels["density"], (9, -7), axis=(2, 1)), first.bbox_min, first.bbox_max,
                   first.material)
    settings = RenderSettings()
    for vol in (first, moved, first):
        scene = Scene(CAM, [vol], [SUN, LAMP], background=[0.05, 0.1, 0.2])
        close(renderer.render(scene, settings).rgba, ref.zbuffer_reference(pack_scene(scene), settings))


def test_sparse_records_survive_frames_shaded_per_ray(renderer):
    # a frame shaded per ray leaves the records alone, so the next shading pass must still
    # clear what the last one left: the bricks the old density filled and the new leaves
    # empty (its right half, in the same rows of the planes as density that stays)
    first = sparse()
    d = first.channels["density"].copy()
    d[:, :, d.shape[2] // 2:] = 0
    moved = Volume(d, first.bbox_min, first.bbox_max, first.material)
    for vol, shading in ((first, "voxel"), (moved, "ray"), (moved, "voxel")):
        assert vol is first or np.abs(vol.channels["density"] - first.channels["density"]).max() > 0.1
        scene = Scene(CAM, [vol], [SUN], background=[0.05, 0.1, 0.2])
        settings = RenderSettings(shading=shading)
        close(renderer.render(scene, settings).rgba, ref.zbuffer_reference(pack_scene(scene), settings))


@pytest.mark.parametrize("vol", [sparse, glow, cloud])
def test_occupancy_matches_reference(renderer, vol):
    scene = Scene(CAM, [glow(), vol()], [SUN])
    packed = pack_scene(scene)
    d_occ = renderer.upload(packed).d_occ
    occ = renderer.gpu.to_host(d_occ, (int(packed.occ_offsets[-1]),), np.uint8).astype(bool)
    for v, a, b in zip(scene.volumes, packed.occ_offsets[:-1], packed.occ_offsets[1:]):
        expected = ref.occupancy_reference(v)
        assert 0 < expected.sum()
        np.testing.assert_array_equal(occ[a:b].reshape(expected.shape), expected)


@pytest.mark.parametrize("nx", [3, 8, 13, 37, 40, 45])
def test_occupancy_of_single_voxels_along_rows(renderer, nx):
    # one row of voxels per volume, density in one voxel, at every x in turn (rows of whole
    # bricks, of a brick cut short, shorter than a brick): it must set its brick and, at a
    # brick's edge, the neighbour that reads it
    vols = []
    for x in range(nx):
        d = np.zeros((1, 1, nx), np.float32)
        d[0, 0, x] = 0.5
        vols.append(Volume(d, [-1, -1, -1], [1, 1, 1], Material(sigma_t=1.0)))
    packed = pack_scene(Scene(CAM, vols, [SUN]))
    d_occ = renderer.upload(packed).d_occ
    occ = renderer.gpu.to_host(d_occ, (int(packed.occ_offsets[-1]),), np.uint8).astype(bool)
    for v, a, b in zip(vols, packed.occ_offsets[:-1], packed.occ_offsets[1:]):
        expected = ref.occupancy_reference(v)
        np.testing.assert_array_equal(occ[a:b].reshape(expected.shape), expected)


def test_kernels_without_argument_types_render_the_same(renderer, monkeypatch):
    # a device that reports no argument types gets untyped kernels (GPU.kernel): slower to
    # launch, the same frame
    import skyfire.render.context as context
    from skyfire.render import Renderer

    asked = []

    def unavailable(k, i):
        asked.append(k.function_name)
        raise AttributeError("no argument info")
    monkeypatch.setattr(context, "_arg_dtype", unavailable)
    untyped = Renderer()
    scene = Scene(CAM, [cloud(), glow()], [SUN, LAMP], background=[0.05, 0.1, 0.2])
    for settings in (RenderSettings(), RenderSettings(method="raytrace")):
        np.testing.assert_array_equal(untyped.render(scene, settings).rgba, renderer.render(scene, settings).rgba)
    assert {"sweep_point_pyramids", "composite", "raytrace"} <= set(asked)


def test_auto_shading_is_per_ray_only_where_it_applies(renderer):
    settings = RenderSettings()
    assert renderer.render(Scene(CAM, [cloud()], [SUN]), settings).metadata["shading"] == "ray"
    for vols, lights in [([cloud()], [SUN, LAMP]), ([cloud()], [LAMP]), ([cloud(Kd=0.5)], [SUN]),
                         ([cloud(), glow()], [SUN]), ([cloud()], [])]:
        scene = Scene(CAM, vols, lights)
        assert renderer.render(scene, settings).metadata["shading"] == "voxel"
        with pytest.raises(ValueError, match="one directional light"):
            renderer.render(scene, RenderSettings(shading="ray"))


def test_auto_composite_takes_slices_only_where_they_apply(renderer):
    settings = RenderSettings()
    one = Scene(CAM, [cloud()], [SUN])
    assert renderer.render(one, settings).metadata["composite"] == "slices"
    two = Scene(CAM, [cloud(), glow()], [SUN])
    assert renderer.render(two, settings).metadata["composite"] == "rays"
    inside = Scene(Camera([0.1, 0.2, 0.3], [0, 0, 1], fov_y=50, width=9, height=7), [cloud()], [SUN])
    grazing = Scene(GRAZING, [cloud()], [SUN])
    for scene in (inside, grazing):
        assert renderer.render(scene, settings).metadata["composite"] == "rays"
        with pytest.raises(ValueError, match="one volume seen from outside"):
            renderer.render(scene, RenderSettings(composite="slices"))


def test_raytrace_pixel_subset_matches_reference(renderer):
    scene = Scene(CAM, [cloud(), tilted()], [SUN])
    px = np.array([[11.5, 9.5], [3.25, 17.0], [20.0, 2.5]], np.float32)
    settings = RenderSettings(method="raytrace")
    f = renderer.render(scene, settings, pixels=px)
    close(f.rgba, ref.raytrace_reference(pack_scene(scene), settings, px))


@pytest.mark.parametrize("method", ["zbuffer", "raytrace"])
def test_volume_order_does_not_matter(renderer, method):
    vols, lights = CASES["overlap-over-add"]
    settings = RenderSettings(method=method, pixels_per_voxel=0)
    a = renderer.render(Scene(CAM, vols, lights), settings).rgba
    b = renderer.render(Scene(CAM, vols[::-1], lights), settings).rgba
    close(b, a)


def test_global_buffer_carries_shadow_between_boxes(renderer):
    # two separate boxes along the light: the far one must be darker when the near one is dense
    def far_box_radiance(near_sigma):
        near = Volume(np.ones((9, 9, 9), np.float32), [-1.2, 1.0, -1.2], [1.2, 2.0, 1.2], Material(sigma_t=near_sigma))
        far = Volume(np.ones((11, 11, 11), np.float32), [-1, -1, -1], [1, 0.5, 1], Material(sigma_t=2.0, albedo=1.0))
        cam = Camera([0, -0.3, -5], [0, -0.3, 0], fov_y=8, width=9, height=9)
        scene = Scene(cam, [near, far], [DirectionalLight([0, -1, 0], [1, 1, 1])])
        zb = renderer.render(scene, RenderSettings(pixels_per_voxel=0)).rgba[4, 4, 0]
        rt = renderer.render(scene, RenderSettings(method="raytrace")).rgba[4, 4, 0]
        return zb, rt

    lit_zb, lit_rt = far_box_radiance(0.0)
    shadowed_zb, shadowed_rt = far_box_radiance(3.0)
    # the near box (depth 1, sigma_t 3) passes exp(-3) of the light to the far box
    assert abs(shadowed_zb / lit_zb - np.exp(-3.0)) < 0.02
    assert abs(shadowed_rt / lit_rt - np.exp(-3.0)) < 0.02


# Ragged sizes (also the Oclgrind set, docs/pocl-notes.md): a one-voxel grid, a grid one
# voxel thick and two wide, an image of one pixel and one 3 wide and 1001 tall; grids and
# particles splatted on them, under a sun and a lamp inside the box (its six pyramids),
# composited by rays and by slices (warped to the output), and raytraced; a sparse grid
# shaded brick by brick.
RAGGED_GRIDS = [(1, 1, 1), (1, 300, 2)]
RAGGED_IMAGES = [(1, 1), (3, 1001)]


def ragged_volume(shape, kind: str):
    """kind: "grid", "sparse" (density in 24 rows of y only: shaded brick by brick,
    its bricks cut short by the grid's edges) or "particles"."""
    lo, hi = [-0.6, -1.0, -0.5], [0.7, 1.0, 0.4]
    if kind != "particles":
        d = np.random.default_rng(5).uniform(0.2, 1.0, shape).astype(np.float32)
        if kind == "sparse":
            d[:, :140] = d[:, 164:] = 0
        return Volume(d, lo, hi, Material(sigma_t=3.0, albedo=0.8))
    from skyfire.phenomena.data import Metaballs
    rng = np.random.default_rng(6)
    centres = rng.uniform(-0.4, 0.3, (12, 3)).astype(np.float32)
    return Volume(Metaballs(centres, rng.uniform(0.1, 0.4, 12).astype(np.float32),
                            {"density": rng.uniform(0.5, 1.0, 12).astype(np.float32)}, np.zeros((4, 4, 4), np.float32),
                            np.zeros((3, 4)), 0.0,
                            shape, lo, hi), material=Material(sigma_t=3.0, albedo=0.8, phase={"type": "hg", "g": 0.3}))


@pytest.mark.oclgrind  # the set pytest --oclgrind runs
@pytest.mark.parametrize("shape,kind", [(s, k) for s in RAGGED_GRIDS for k in ("grid", "sparse", "particles")
                                         if s != (1, 1, 1) or k != "sparse"],  # one voxel is not sparse
                         ids=lambda x: "x".join(map(str, x)) if isinstance(x, tuple) else x)
@pytest.mark.parametrize("image", RAGGED_IMAGES, ids=lambda s: "x".join(map(str, s)))
@pytest.mark.parametrize("way", [dict(pixels_per_voxel=0), dict(pixels_per_voxel=0.7),
                                 dict(method="raytrace", step=4.0, shadow_step=4.0)], ids=["rays", "auto", "raytrace"])
def test_ragged_sizes_match_reference(renderer, shape, image, kind, way):
    cam = Camera([0.4, 0.3, -4], [0, 0, 0], fov_y=100, width=image[0], height=image[1])  # most rays miss: fast twins
    scene = Scene(cam, [ragged_volume(shape, kind)],
                  [DirectionalLight([0.4, -1, 0.3], [2, 2, 2]), PointLight([0.05, 0.1, -0.05], [1, 1, 1])])
    settings = RenderSettings(**way)
    f = renderer.render(scene, settings)
    packed = pack_scene(scene)
    expected = (ref.raytrace_reference(packed, settings) if settings.method == "raytrace"
                else ref.zbuffer_reference(packed, settings))
    assert expected[..., 3].max() > 0.1  # the volume is in view
    close(f.rgba, expected)
