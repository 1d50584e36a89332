"""Lightning through the renderer (issue 18): the segment splat and its twin, energy and
flux conserved however thin the channel, eq. 12's additive blending, a bolt dimmed by the
cloud in front of it, the bolt lighting its cloud, and a small storm against a converged
raytrace."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from skyfire.phenomena import Lightning
from skyfire.render import (AmbientLight, Camera, ChannelEmission, DirectionalLight, Material, PointLight,
                            RenderSettings, Scene, Volume)
from skyfire.render import reference as ref
from skyfire.render.gpu_scene import OCC_BRICK, pack_scene
from skyfire.render.metrics import relative_rms as rrms
from skyfire.render.segments import (GLOW_REACH, IMAGE_TILE, RECORD, SegmentSplat, glow_grid, glow_norms,
                                     gauss_legendre, image_bins, projected_capsule, ramp)

from .conftest import smooth_density
from .test_kernels import close
from .tolerances import (BOLT_FLUX_RTOL, DIMMING_RTOL, GLOW_ENERGY_RTOL, KERNEL_VS_REFERENCE_ATOL,
                         KERNEL_VS_REFERENCE_RTOL, RAYTRACE_CONVERGED_RRMS, SEGMENT_ENERGY_RTOL,
                         SEGMENT_CORE_QUADRATURE_RRMS, SEGMENT_GLOW_QUADRATURE_RRMS, SEGMENT_IMAGE_VS_RAYTRACE_RRMS,
                         ZBUFFER_VS_RAYTRACE_RRMS)

BOLT = Lightning(seed=3, generations=2)
PEAK = BOLT.connect_time  # the return stroke: every segment at full intensity
GLOWING = Material(sigma_t=0.0, emission=ChannelEmission(), blend="add")


def bolt_volume(resolution=(23, 37, 19), glow=0.0, data=None, **kw) -> Volume:
    """The default bolt at its return stroke on a grid of odd sizes, glowing or not."""
    data = BOLT.segments(PEAK) if data is None else data
    return Volume(SegmentSplat(data, resolution, glow_radius=0.03, glow_strength=glow, **kw), material=GLOWING,
                  name="bolt")


def channel_power(data, glow=0.0) -> np.ndarray:
    """(3,) sum of intensity per length times length over the segments: their energy in the
    grid over 4 pi (render/segments.py), the glow's added."""
    length = np.linalg.norm(data.end.astype(np.float64) - data.start, axis=1)
    return (data.emission.astype(np.float64) * length[:, None]).sum(0) * (1 + glow)


def image_flux(rgba: np.ndarray, cam: Camera) -> np.ndarray:
    """(3,) the image's radiance times each pixel's solid angle, summed: the irradiance the
    bolt gives the camera."""
    y, x = np.mgrid[0:cam.height, 0:cam.width] + 0.5
    _, d = cam.rays(x, y)
    pixel = (2 * np.tan(np.radians(cam.fov_y) / 2) / cam.height) ** 2
    return (rgba[..., :3] * (pixel * (d @ cam.forward) ** 3)[..., None]).sum((0, 1))


def far_flux(data, eye) -> np.ndarray:
    """(3,) the irradiance at `eye` of segments whose size is small against their distance:
    sum of intensity per length times length over distance squared."""
    mid = 0.5 * (data.start.astype(np.float64) + data.end)
    length = np.linalg.norm(data.end.astype(np.float64) - data.start, axis=1)
    return (data.emission * (length / ((mid - eye) ** 2).sum(1))[:, None]).sum(0)


# ---------------------------------------------------------------- the profile


def test_ramp_is_a_partition_of_unity_along_the_channel():
    u = np.linspace(-1.5, 1.5, 301)
    np.testing.assert_allclose(ramp(u) + ramp(-u), 1.0, atol=1e-15)
    assert abs(ramp(-1.0)) < 1e-15 and abs(ramp(1.0) - 1.0) < 1e-15  # the bump integrates to 1
    # consecutive segments of a straight channel add to exactly 1 where they meet
    s = np.linspace(-0.5, 2.5, 601)
    w = 0.7
    H = lambda s0, length: ramp((s - s0) / w) - ramp((s - s0 - length) / w)
    np.testing.assert_allclose(H(0.0, 1.0) + H(1.0, 1.0), H(0.0, 2.0), atol=1e-12)


def test_glow_norm_makes_the_cross_section_integral_one():
    # against a fine midpoint rule of the profile over the disc (independent of the
    # Gauss-Legendre quadrature the norm uses)
    radius, width = 0.03, np.array([0.002, 0.01])
    c = glow_norms(width, radius)
    reach = GLOW_REACH * radius
    rho = (np.arange(200000) + 0.5) * reach / 200000
    for ci, w in zip(c, width):
        q = np.sqrt(rho ** 2 + w ** 2)
        f = ci * np.exp(-q / radius) / q * (1 - (rho / reach) ** 2) ** 2
        assert abs((2 * np.pi * rho * f).sum() * reach / 200000 - 1) < 1e-6


@pytest.mark.parametrize("n", [1, 2, 5, 64, 512])
def test_gauss_legendre_integrates_polynomials_up_to_degree_2n_minus_1_exactly(n):
    # the glow's norm's rule (GLOW_QUADRATURE = 512), found without an eigenproblem:
    # integral over [-1, 1] of x^k is 2 / (k + 1) for even k, 0 for odd, for k < 2n
    x, w = gauss_legendre(n)
    assert np.all(np.diff(x) > 0) and np.all(w > 0)
    for k in range(0, min(2 * n, 60)):
        assert abs(w @ x ** k - (2.0 / (k + 1) if k % 2 == 0 else 0.0)) < 1e-13
    if n <= 64:   # numpy's (an eigenproblem)
        xr, wr = np.polynomial.legendre.leggauss(n)
        np.testing.assert_allclose(x, xr, rtol=0, atol=1e-14)
        np.testing.assert_allclose(w, wr, rtol=1e-11)


def record(glow: bool, width: float = 0.006, radius: float = 0.03, length: float = 0.09) -> np.ndarray:
    """(RECORD,) float64: a core of core width `width`, or a chord's glow of radius
    `radius` around it (SegmentSplat.records' layout), from the origin along y."""
    from skyfire.render.segments import RECORD
    r = np.zeros(RECORD)
    r[3], r[4:7], r[13:16] = length, [0.0, 1.0, 0.0], 1.0
    if glow:
        r[9], r[10], r[11], r[12] = glow_norms(np.array([width]), radius)[0], 1 / radius, width ** 2, GLOW_REACH * radius
    else:
        r[7], r[8] = 2 * width, 1 / (np.pi * width ** 2)
    return r


@pytest.mark.parametrize("glow, ratio", [(False, 5.0), (True, 5.0), (True, 20.0)])
def test_a_records_line_integral_matches_a_fine_rule_along_the_ray(glow, ratio):
    # the quadrature segments_image integrates each record with (its twin, which the image
    # tests hold the kernel to): 8 nodes in tau for a core, GLOW_NODES in v for a glow, on
    # rays from an eye 2.4 away through random points of the support, against a fine
    # midpoint rule of the profile itself along each ray; glow radius over core width 5 (the
    # configs') and 20
    from skyfire.render.segments import profile
    rng = np.random.default_rng(7)
    rec = record(glow, width=0.03 / ratio)
    reach = rec[12] if glow else rec[7]
    target = np.stack([rng.uniform(-reach, reach, 300), rng.uniform(-reach, rec[3] + reach, 300),
                       rng.uniform(-reach, reach, 300)], 1)
    eye = rng.normal(size=(300, 3)) * [1.0, 0.4, 1.0]   # mostly across the axis, as a camera sees a bolt
    eye = target + 2.4 * eye / np.linalg.norm(eye, axis=1, keepdims=True)
    d = (target - eye) / np.linalg.norm(target - eye, axis=1, keepdims=True)
    got = np.array([ref.segment_line_integrals(rec, o, di[None])[0] for o, di in zip(eye, d)])
    # the support lies within half the length and sqrt(2) reaches of the midpoint
    mid = np.array([0.0, rec[3] / 2, 0.0])
    half = rec[3] / 2 + np.sqrt(2) * reach
    centre = ((mid - eye) * d).sum(1)
    n = 4000
    t = centre[:, None] + half * ((np.arange(n) + 0.5) / n * 2 - 1)
    points = eye[:, None, :] + t[..., None] * d[:, None, :]
    fine = profile(rec[None], points[..., None, :])[..., 0].sum(1) * 2 * half / n
    assert fine.max() > 0 and np.count_nonzero(fine) > 250
    assert rrms(got, fine) < (SEGMENT_GLOW_QUADRATURE_RRMS if glow else SEGMENT_CORE_QUADRATURE_RRMS)


# ---------------------------------------------------------------- the splat against its twin


@pytest.fixture(scope="module")
def gpu():
    from skyfire.render.context import GPU
    return GPU()


def device_emission(gpu, vol: Volume, state=None, out=None):
    """The emission channel the device builds, (3, nz, ny, nx), and the occupancy it writes;
    into `out` (a new buffer if None), whose place `state` is (ChannelProvider.upload)."""
    p = vol.provider
    n = int(np.prod(p.shape))
    out = gpu.empty(4 * 3 * n) if out is None else out
    nocc = int(np.prod(-(-vol.dims // OCC_BRICK)))
    occ = gpu.empty(nocc)
    p.upload(gpu, vol.world_to_index(), out, {"emission": 0}, (occ, 0), state)
    return gpu.to_host(out, (3,) + p.shape), gpu.to_host(occ, (nocc,), np.uint8)


@pytest.mark.parametrize("glow, rotation", [(0.0, None), (1.0, None), (0.6, (15, -30, 40))])
def test_segment_splat_matches_its_twin(gpu, glow, rotation):
    vol = bolt_volume(glow=glow)
    vol = Volume(vol.provider, material=GLOWING, rotation=rotation)
    got, occ = device_emission(gpu, vol)
    expected = np.moveaxis(vol.arrays()["emission"], -1, 0)
    assert expected.max() > 100  # the channel is in the grid
    np.testing.assert_allclose(got, expected, rtol=KERNEL_VS_REFERENCE_RTOL,
                               atol=KERNEL_VS_REFERENCE_ATOL * expected.max())
    # the occupancy it writes is that of its grid (composite.cl's rule, every channel)
    grid = Volume({"density": expected.max(axis=0)}, vol.bbox_min, vol.bbox_max, rotation=rotation)
    np.testing.assert_array_equal(occ.reshape(-1) != 0, ref.occupancy_reference(grid).reshape(-1))


def test_a_flash_splatted_at_one_place_frame_after_frame_matches_its_twin(gpu):
    # the splat keeps which bricks it left without segments and does not write them again;
    # frames of a strike (lit, dark, lit) at one place each equal their twin
    state = {}
    lit, dark = bolt_volume(), bolt_volume(data=BOLT.segments(BOLT.start_time - 1.0))
    out = gpu.empty(4 * 3 * int(np.prod(lit.shape)))
    for vol in (lit, dark, lit, dark):
        got, _ = device_emission(gpu, vol, state, out)
        np.testing.assert_allclose(got, np.moveaxis(vol.arrays()["emission"], -1, 0), rtol=KERNEL_VS_REFERENCE_RTOL,
                                   atol=KERNEL_VS_REFERENCE_ATOL * 1e3)


CAM = Camera([0.3, 0.55, -2.6], [0.1, 0.5, 0.0], fov_y=34, width=23, height=29)
WAYS = {"rays": RenderSettings(composite="rays", pixels_per_voxel=0),
        "slices": RenderSettings(composite="slices", pixels_per_voxel=2),
        "raytrace": RenderSettings(method="raytrace"),
        "raytrace of the grid": RenderSettings(method="raytrace", raytrace_density="grid")}


@pytest.mark.parametrize("way", WAYS)
@pytest.mark.parametrize("glow", [0.0, 0.8])
def test_bolt_through_every_compositor_matches_its_twin(renderer, way, glow):
    settings = WAYS[way]
    scene = Scene(CAM, [bolt_volume(glow=glow)], [DirectionalLight([0, -1, 0], 1)], background=[0.02, 0.02, 0.04])
    twin = ref.raytrace_reference if settings.method == "raytrace" else ref.zbuffer_reference
    expected = twin(pack_scene(scene), settings)
    assert expected[..., :3].max() > 5  # the bolt is in view
    close(renderer.render(scene, settings).rgba, expected)


# ---------------------------------------------------------------- a bolt straight into the image

# a camera close enough that the glows are drawn at 2 x 2 pixels each (glow_scale), on odd sizes
NEAR = Camera([0.35, 0.45, -1.1], [0.1, 0.55, 0.0], fov_y=10, width=45, height=37)


@pytest.mark.parametrize("cam, glow, rotation", [(CAM, 0.0, None), (CAM, 0.8, (15, -30, 40)), (NEAR, 0.8, None)])
def test_a_bolt_drawn_into_the_image_matches_its_twin(renderer, cam, glow, rotation):
    # the kernel's tiles hold every record reaching a pixel (the twin loops over all of
    # them at every pixel); the glows at fewer pixels, added bilinearly
    vol = bolt_volume(glow=glow)
    scene = Scene(cam, [Volume(vol.provider, material=Material(sigma_t=0.0, emission=ChannelEmission(scale=0.7),
                                                               blend="add"), rotation=rotation)], [],
                  background=[0.02, 0.02, 0.04])
    f = renderer.render(scene)
    assert f.metadata["composite"] == "segments" and f.metadata["glow_scale"] == (2 if cam is NEAR else 1)
    expected = ref.segment_image_reference(scene)
    assert expected[..., :3].max() > 5  # the bolt is in view
    close(f.rgba, expected)


@pytest.mark.parametrize("scale", [None, 2])
def test_image_bins_list_a_record_in_every_tile_its_support_reaches(scale):
    # segments_image integrates a record only in the tiles image_bins lists it in: every pixel
    # whose ray meets a record's support (the twin's line integral is not 0) lies in such a
    # tile; cores and glows near the eye, off the view's axis, across the image's edges and
    # reaching behind the eye, in the camera's image and in the glows' (pixel (i, j) at the
    # camera's (scale (i - 1/2), scale (j - 1/2)): glow_grid)
    rng = np.random.default_rng(11)
    cam = Camera([0.0, 0.0, -1.0], [0.0, 0.0, 0.0], fov_y=100, width=81, height=61)
    n = 40
    rec = np.zeros((n, RECORD))
    axis = rng.normal(size=(n, 3))
    rec[:, 4:7] = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    rec[:, 3] = rng.uniform(0.01, 0.3, n)
    rec[:, 0:3] = rng.uniform([-1.1, -0.8, -0.95], [1.1, 0.8, 1.5], (n, 3)) - 0.5 * rec[:, 3:4] * rec[:, 4:7]
    rec[:4, 2] = rng.uniform(-1.1, -0.9, 4)   # about the eye's plane
    depth = rng.uniform(0.1, 0.4, 16)   # near the eye, far off the view's axis: the projection stretched most
    rec[4:20, 0:3] = np.stack([depth * rng.uniform(-1.6, 1.6, 16), depth * rng.uniform(-1.2, 1.2, 16), depth - 1.0], -1)
    core, glow = np.arange(n) % 2 == 0, np.arange(n) % 2 == 1
    rec[core, 7] = rng.uniform(0.01, 0.15, core.sum())
    rec[core, 8] = 1.0
    reach = rng.uniform(0.05, 0.4, glow.sum())
    rec[glow, 9], rec[glow, 10], rec[glow, 11], rec[glow, 12] = 1.0, GLOW_REACH / reach, (0.1 * reach) ** 2, reach
    rec[:, 13:16] = 1.0
    w, h = (cam.width, cam.height) if scale is None else glow_grid(cam, scale)
    k, shift = (1, 0.0) if scale is None else (scale, -0.5 * scale)
    j, i = np.mgrid[0:h, 0:w]
    o, d = cam.rays(k * (i.ravel() + 0.5) + shift, k * (j.ravel() + 0.5) + shift)
    tiles = (j.ravel() // IMAGE_TILE[1]) * -(-w // IMAGE_TILE[0]) + i.ravel() // IMAGE_TILE[0]
    start, items, (nx, ny) = image_bins(rec.astype(np.float32), cam, scale)
    assert (nx, ny) == (-(-w // IMAGE_TILE[0]), -(-h // IMAGE_TILE[1]))
    listed = {(t, int(r)) for t in range(nx * ny) for r in items[start[t]:start[t + 1]]}
    ends, radius = projected_capsule(rec, cam, k, 0.0 if scale is None else 1.0)
    seen = 0
    for r in range(n):
        hit = ref.segment_line_integrals(rec[r], o, d) > 0
        seen += hit.any()
        assert {(int(t), r) for t in tiles[hit]} <= listed, f"record {r}: a pixel its support reaches is not listed"
        # the pixels it reaches lie in its capsule (the tiles' bound without their half diagonal)
        a, u = ends[0, r], ends[1, r] - ends[0, r]
        c = np.stack([i.ravel()[hit], j.ravel()[hit]], -1) + 0.5 - a
        t = np.clip(c @ u / max(u @ u, 1e-30), 0.0, 1.0)
        assert np.all(np.linalg.norm(c - t[:, None] * u, axis=1) <= radius[r]), f"record {r} reaches past its capsule"
    assert seen > 0.6 * n and len(items) < 0.8 * n * nx * ny   # records in view, not every record in every tile


@pytest.mark.parametrize("cam", [CAM, NEAR])
def test_a_bolt_drawn_into_the_image_matches_a_converged_raytrace(renderer, cam):
    # the independent reference: raytrace marching the segments themselves, converged
    scene = Scene(cam, [bolt_volume(glow=0.8)], [], background=[0.02, 0.02, 0.04])
    fine, finer = (renderer.render(scene, RenderSettings(method="raytrace", step=s)).rgba for s in (0.25, 0.125))
    assert rrms(fine, finer) < RAYTRACE_CONVERGED_RRMS
    zb = renderer.render(scene)
    assert zb.metadata["composite"] == "segments"
    assert rrms(zb.rgba, finer) < SEGMENT_IMAGE_VS_RAYTRACE_RRMS


def test_composite_segments_needs_a_bolt_and_draws_bolts_over_clouds(renderer):
    cloud = Volume(smooth_density((9, 9, 9)), [-1, -1, -1], [1, 1, 1])
    sun = [DirectionalLight([0, -1, 0], 1)]
    with pytest.raises(ValueError, match="needs a bolt"):
        renderer.render(Scene(CAM, [cloud], sun), RenderSettings(composite="segments"))
    scene = Scene(CAM, [bolt_volume(), cloud], sun)
    for composite in ("auto", "segments"):  # the cloud alone composited (by slices), the bolt over it
        f = renderer.render(scene, RenderSettings(composite=composite))
        assert f.metadata["bolts"] == "segments" and f.metadata["composite"] == "slices"
    f = renderer.render(scene, RenderSettings(composite="rays"))  # the bolt in the grid
    assert "bolts" not in f.metadata and f.metadata["composite"] == "rays"


@pytest.mark.parametrize("cam, glow, rotation", [(CAM, 0.0, None), (NEAR, 0.8, (10, 25, -15))])
def test_a_bolt_drawn_over_clouds_matches_its_twin(renderer, cam, glow, rotation):
    # the cloud composited without the bolt, the bolt drawn into the image over it, each
    # node dimmed by the eye's transmittance (the point sweep from the eye, read in the box,
    # at its exit beyond, 1 - alpha beyond the last box); the bolt runs in front of, through
    # and behind the clouds; two absorbing volumes (their transmittances multiply), odd sizes
    clouds = [Volume(smooth_density((9, 11, 13), seed=1), [-0.25, 0.3, -0.3], [0.45, 0.75, 0.25],
                     Material(sigma_t=5.0, albedo=0.9), rotation=rotation, name="cloud"),
              Volume(smooth_density((7, 9, 5), seed=2), [0.0, 0.55, 0.1], [0.5, 0.9, 0.5],
                     Material(sigma_t=3.0, albedo=0.8), name="puff")]
    scene = Scene(cam, [clouds[0], bolt_volume(glow=glow), clouds[1]], [DirectionalLight([0.2, -1, 0.3], 1.5)],
                  background=[0.02, 0.02, 0.04])
    f = renderer.render(scene)
    assert f.metadata["bolts"] == "segments" and f.metadata["glow_scale"] == (2 if cam is NEAR else 1)
    expected = ref.segment_image_reference(scene)
    bolt_alone = ref.segment_image_reference(dataclasses.replace(scene, volumes=[scene.volumes[1]]))
    cloud_alone = ref.zbuffer_reference(pack_scene(dataclasses.replace(scene, volumes=clouds)), RenderSettings())
    dimmed = expected[..., :3] - cloud_alone[..., :3]
    assert bolt_alone[..., :3].max() > 5 and cloud_alone[..., 3].max() > 0.5  # both in view
    assert (dimmed < 0.8 * (bolt_alone[..., :3] - scene.background)).any()  # the clouds dim the bolt
    close(f.rgba, expected)


# ---------------------------------------------------------------- energy, thin channels


@pytest.mark.parametrize("glow", [0.0, 1.0])
def test_segment_energy_is_conserved_across_resolutions(glow):
    # the grid's sum of emission times the voxel's volume is the channel's power at every
    # resolution, from voxels 12 times the channel's radius (drawn a voxel wide) to a third
    data = BOLT.segments(PEAK)
    for resolution in (24, 48, 96, 256):
        vol = bolt_volume(resolution, glow, data)
        energy = vol.arrays()["emission"].reshape(-1, 3).sum(0, dtype=np.float64) * np.prod(vol.voxel_size)
        np.testing.assert_allclose(energy, channel_power(data, glow), rtol=GLOW_ENERGY_RTOL if glow else
                                   SEGMENT_ENERGY_RTOL)


@pytest.mark.parametrize("distance", [3.0, 12.0, 30.0])
def test_a_channel_thinner_than_a_voxel_or_a_pixel_neither_vanishes_nor_flickers(renderer, distance):
    # the image's flux (its irradiance at the camera) is the channel's: 3 units away a
    # voxel spans pixels, 30 away a pixel spans 8 voxels at 128^3; moving the camera by
    # parts of a pixel changes nothing (a line sampled by rays a pixel apart would flicker)
    data = BOLT.segments(PEAK)
    for resolution in (32, 64, 128):
        fluxes = []
        for shift in np.linspace(0.0, 0.02, 3):
            cam = Camera([0.1 + shift, 0.5, -distance], [0.1 + shift, 0.5, 0.0], fov_y=30, width=96, height=80)
            pixel = 2 * np.tan(np.radians(cam.fov_y) / 2) / cam.height
            vol = bolt_volume(resolution, data=data, eye=cam.position, pixel_angle=pixel)
            fluxes.append(image_flux(renderer.render(Scene(cam, [vol], []), RenderSettings()).rgba, cam)
                          / far_flux(data, cam.position))
        np.testing.assert_allclose(fluxes, 1.0, rtol=BOLT_FLUX_RTOL, err_msg=f"resolution {resolution}")


# ---------------------------------------------------------------- blending and dimming


def halves(data):
    """The bolt's segments split in two, each on the whole bolt's box."""
    half = len(data.start) // 2
    return [dataclasses.replace(data, **{k: getattr(data, k)[part] for k in
                                         ("start", "end", "radius", "emission", "generation")},
                                parent=np.full(len(data.start[part]), -1, np.int32))
            for part in (slice(0, half), slice(half, None))]


def test_additive_blending_adds_as_eq_12_says(renderer):
    # F = A_s (R_s, G_s, B_s) + (R_d, G_d, B_d): a bolt adds its light to what is behind
    # it (a background, another bolt) and takes none away (alpha 0: it does not occlude);
    # the bolt split into two volumes on the same grid (the same samples along every ray)
    # is the sum of the two, and the whole bolt
    data = BOLT.segments(PEAK)
    whole = bolt_volume(data=data)
    first, second = (Volume(bolt_volume(data=part).provider, whole.bbox_min, whole.bbox_max, GLOWING)
                     for part in halves(data))
    background = np.array([0.3, 0.2, 0.1])
    for settings in (RenderSettings(composite="rays"), RenderSettings(method="raytrace")):
        one, two = (renderer.render(Scene(CAM, [v], []), settings).rgba for v in (first, second))
        np.testing.assert_array_equal(one[..., 3], 0.0)
        assert one[..., :3].max() > 5 and two[..., :3].max() > 5
        over = renderer.render(Scene(CAM, [first], [], background=background), settings).rgba
        np.testing.assert_allclose(over[..., :3], one[..., :3] + background, rtol=1e-6, atol=1e-6)
        both = renderer.render(Scene(CAM, [first, second], []), settings).rgba
        scale = both[..., :3].max()
        np.testing.assert_allclose(both[..., :3], one[..., :3] + two[..., :3], rtol=1e-5, atol=1e-6 * scale)
        np.testing.assert_allclose(both, renderer.render(Scene(CAM, [whole], []), settings).rgba, rtol=1e-5,
                                   atol=1e-6 * scale)


def test_a_kept_bolt_follows_its_channel_when_the_scene_changes(renderer):
    # Renderer keeps an unchanged provider's grid (keep_unchanged); a bolt's emission
    # channel lies after every volume's density, so another volume coming moves it: it is
    # built anew there, and kept from then on
    data = BOLT.segments(PEAK)
    first, second = (Volume(bolt_volume(data=part).provider, material=GLOWING) for part in halves(data))
    settings = RenderSettings(composite="rays")
    renderer.render(Scene(CAM, [first], []), settings)
    scene = Scene(CAM, [first, second], [])
    expected = ref.zbuffer_reference(pack_scene(scene), settings)
    for kept in (0, 2):
        f = renderer.render(scene, settings)
        assert f.metadata["textures_kept"] == kept
        close(f.rgba, expected)


def test_a_bolt_behind_a_dense_cloud_is_dimmed_by_exactly_its_transmittance(renderer):
    # the cloud's transmittance along each pixel's ray is 1 - alpha (the bolt takes none
    # away); what the bolt adds behind it is that times what it adds behind the same cloud
    # made transparent (the same samples along every ray)
    bolt = Lightning(start=(0.0, 0.6, 0.0), target=(0.15, -0.6, 0.05), seed=4, generations=1, segment_length=0.03,
                     radius=0.03, intensity=0.5)
    data = bolt.segments(bolt.connect_time)
    vol = Volume(SegmentSplat(data, 48, glow_radius=0.06, glow_strength=0.5), material=GLOWING, name="bolt")
    dark = Volume(vol.provider, material=Material(sigma_t=0.0, emission=ChannelEmission(scale=0.0), blend="add"))
    cloud = Volume(smooth_density((17, 19, 21), seed=2), [-0.6, -0.7, -1.6], [0.6, 0.7, -0.8],
                   Material(sigma_t=6.0, albedo=0.9), name="cloud")
    clear = dataclasses.replace(cloud, material=Material(sigma_t=0.0))
    cam = Camera([0.0, 0.0, -4.0], [0.0, 0.0, 0.0], fov_y=40, width=48, height=40)
    sun = [DirectionalLight([0.3, -1, 0.4], [2, 2, 2])]
    # the bolt in the grid (rays), drawn into the image over the cloud (auto), raytraced
    for settings in (RenderSettings(composite="rays"), RenderSettings(), RenderSettings(method="raytrace")):
        both = renderer.render(Scene(cam, [cloud, vol], sun), settings).rgba
        cloud_alone = renderer.render(Scene(cam, [cloud, dark], sun), settings).rgba
        unhidden = renderer.render(Scene(cam, [clear, vol], sun), settings).rgba
        T = 1.0 - both[..., 3]
        behind = unhidden[..., 1] > 0.05
        assert T[behind].min() < 0.1 and T[behind].max() > 0.8  # a dense cloud over much of the bolt
        np.testing.assert_array_equal(both[..., 3], cloud_alone[..., 3])
        np.testing.assert_allclose(both[..., :3] - cloud_alone[..., :3], T[..., None] * unhidden[..., :3],
                                   rtol=DIMMING_RTOL, atol=DIMMING_RTOL * unhidden[..., :3].max())


# ---------------------------------------------------------------- the bolt lights its cloud

SMALL_STORM = """
[camera]
position = [0.0, -0.6, -4.0]
look_at = [0.0, -0.1, 0.0]
fov_y = 42.0
width = 48
height = 40

[render]
background = [0.01, 0.01, 0.02]

[[lights]]
type = "ambient"
radiance = 0.02

[[volumes]]
type = "grid"
file = "density.npy"
bbox_min = [-1.0, 0.1, -0.8]
bbox_max = [1.0, 0.9, 0.8]
sigma_t = 8.0
albedo = 0.9
phase = {{ type = "hg", g = 0.3 }}

[[volumes]]
type = "lightning"
start = [0.0, 0.3, 0.0]
target = [0.2, -1.3, -0.1]
seed = 4
generations = 1
segment_length = 0.04
radius = 0.06
intensity = 1.0
start_time = -0.32
resolution = 112
glow_radius = 0.1
glow_strength = 0.3
lights_cloud = {lights}
"""


def small_storm(tmp_path: Path, lights: bool = True, thin: bool = False) -> Scene:
    """A cloud above a bolt that runs from inside its base to below it, at the return
    stroke, the bolt's grid fine enough to resolve its channel (7 voxels across); `thin`:
    a channel of radius 0.01 on a grid of 48 (drawn 0.035 wide: its voxel), half a voxel of
    the cloud's (0.07), as configs/storm.toml's is a third of its cloud's voxel."""
    from skyfire.pipelines.config import load_config
    np.save(tmp_path / "density.npy", smooth_density((19, 23, 29), seed=6))
    path = tmp_path / "storm.toml"
    text = SMALL_STORM.format(lights=str(lights).lower())
    if thin:
        text = text.replace("radius = 0.06", "radius = 0.01").replace("resolution = 112", "resolution = 48")
    path.write_text(text)
    return load_config(path).scene(1)[0]


def test_the_bolt_lights_its_cloud_as_raytrace_does_with_the_same_lights(renderer, tmp_path):
    lit, unlit = small_storm(tmp_path), small_storm(tmp_path, lights=False)
    points = [l for l in lit.lights if isinstance(l, PointLight)]
    assert len(points) >= 2 and not any(isinstance(l, PointLight) for l in unlit.lights)
    zb = renderer.render(lit, RenderSettings(pixels_per_voxel=0)).rgba
    cloud = zb[..., 3] > 0.3
    dark = renderer.render(unlit, RenderSettings(pixels_per_voxel=0)).rgba
    assert zb[cloud, :3].mean() > 1.3 * dark[cloud, :3].mean()
    # the cloud in the bolt's light alone (the channel's own emission off): raytrace with
    # the same lights
    bolt = lit.volumes[1]
    unseen = dataclasses.replace(lit, volumes=[lit.volumes[0], dataclasses.replace(
        bolt, material=dataclasses.replace(bolt.material, emission=ChannelEmission(scale=0.0)))])
    fine = renderer.render(unseen, RenderSettings(method="raytrace", step=0.25, shadow_step=0.25)).rgba
    zb_unseen = renderer.render(unseen, RenderSettings(pixels_per_voxel=0)).rgba
    assert rrms(zb_unseen[cloud], fine[cloud]) < ZBUFFER_VS_RAYTRACE_RRMS


@pytest.mark.parametrize("thin", [False, True])
def test_zbuffer_matches_a_converged_raytrace_of_a_small_storm(renderer, tmp_path, thin):
    # the bolt drawn into the image over the cloud (a thin channel in the cloud's grid, by
    # rays, was 4.3 % off)
    scene = small_storm(tmp_path, thin=thin)
    fine = renderer.render(scene, RenderSettings(method="raytrace", step=0.25, shadow_step=0.25)).rgba
    finer = renderer.render(scene, RenderSettings(method="raytrace", step=0.125, shadow_step=0.125)).rgba
    assert rrms(fine, finer) < RAYTRACE_CONVERGED_RRMS
    assert finer[..., :3].max() > 10 and finer[..., 3].max() > 0.5  # the bolt and the cloud in view
    zb = renderer.render(scene, RenderSettings(pixels_per_voxel=0))
    assert rrms(zb.rgba, finer) < ZBUFFER_VS_RAYTRACE_RRMS
    assert zb.metadata["bolts"] == "segments"


# ---------------------------------------------------------------- point lights with a size

ROOM = Camera([0.4, 0.2, -4.5], [0, 0, 0], fov_y=35, width=21, height=17)


def test_point_lights_with_a_radius_match_their_twins(renderer):
    # several point lights of a size (PointLight.radius) inside and beside a cloud, shaded
    # in one pass, with a sun first and after
    vol = Volume(smooth_density((13, 11, 17), seed=3), [-1, -0.8, -1.2], [1, 0.9, 1.1],
                 Material(sigma_t=4.0, albedo=0.9, phase={"type": "mix", "lobes": [{"type": "hg", "g": 0.7, "weight": 0.6},
                                                                                   {"type": "hg", "g": -0.2, "weight": 0.4}]}),
                 rotation=[10, -15, 20])
    lamps = [PointLight([0.1, -0.3, 0.2], [1, 0.8, 0.6], 0.3), PointLight([-1.6, 0.4, -0.3], [3, 3, 3], 0.5),
             PointLight([0.8, 1.5, 0.4], [2, 1, 1])]
    for lights in ([DirectionalLight([0.3, -1, 0.5], [2, 2, 2]), *lamps], [*lamps, AmbientLight([0.1, 0.1, 0.2])]):
        scene = Scene(ROOM, [vol], lights, background=[0.05, 0.1, 0.2])
        settings = RenderSettings(pixels_per_voxel=0)
        close(renderer.render(scene, settings).rgba, ref.zbuffer_reference(pack_scene(scene), settings))


def test_a_point_light_of_a_size_irradiates_as_intensity_over_distance_and_radius_squared(renderer):
    # a thin, barely absorbing slab lit by a point light of radius r straight in front of
    # it: single scattering toward the eye is sigma_s * phase * I / (d^2 + r^2) per unit
    # length through it; compare the ratio of two radii, where the phase and the slab's
    # depth cancel
    slab = Volume(np.ones((3, 9, 9), np.float32), [-1, -1, -0.01], [1, 1, 0.01], Material(sigma_t=0.01, albedo=1.0))
    cam = Camera([0, 0, -3], [0, 0, 0], fov_y=2, width=3, height=3)
    values = {}
    for radius in (0.0, 1.2):
        scene = Scene(cam, [slab], [PointLight([0, 0, -2.0], [5, 5, 5], radius)])
        for settings in (RenderSettings(pixels_per_voxel=0), RenderSettings(method="raytrace")):
            values[radius, settings.method] = renderer.render(scene, settings).rgba[1, 1, 1]
    for method in ("zbuffer", "raytrace"):
        np.testing.assert_allclose(values[1.2, method] / values[0.0, method], 2.0 ** 2 / (2.0 ** 2 + 1.2 ** 2),
                                   rtol=1e-3)


def test_point_lights_in_a_sparse_cloud_skip_its_empty_slices_and_change_nothing(renderer):
    # a light below and beside a cloud whose density lies in a few bricks: its pyramids start at
    # the first slice whose plane holds density and stop after the last whose footprint does
    # (render/sweep.py, point_slices)
    d = smooth_density((29, 41, 37), seed=7)
    d = np.where(d > 0.6, d - 0.6, 0).astype(np.float32)
    d[:, :2] = 0.5  # a base along the box's bottom face
    d[:, :, 24:] = 0.0  # nothing on the side of the light beside the box
    vol = Volume(d, [-1, -1.1, -0.8], [1, 1.1, 0.8], Material(sigma_t=30.0, albedo=0.8))
    from skyfire.render.gpu_scene import OCC_SHIFT, light_in_index_space, slice_order, sweep_passes
    from skyfire.render.sweep import point_slices
    scene = Scene(ROOM, [vol], [PointLight([1.6, -2.5, 0.1], [20, 20, 20], 0.2), PointLight([0.0, 0.1, 0.0], [1, 1, 1])])
    settings = RenderSettings(pixels_per_voxel=0)
    close(renderer.render(scene, settings).rgba, ref.zbuffer_reference(pack_scene(scene), settings))
    # the slices kept: the pyramid along x of the light beside the box starts where its
    # plane first holds density (the bicubic lookups read the whole plane), and the side
    # pyramids stop where their footprint last meets it
    packed = pack_scene(scene)
    occ = ref.occupancy_reference(vol)
    lpos = packed.lights[0, 0]
    kept = {(a, s): (point_slices(occ, vol.dims, light_in_index_space(lpos, vol), a, slice_order(lpos, vol, a, s)),
                     len(slice_order(lpos, vol, a, s))) for a, s in sweep_passes(lpos, vol)}
    assert all(j1 <= n for (j0, j1), n in kept.values())
    assert any(j0 > 0 for (j0, _), _ in kept.values()) and any(j1 < n for (_, j1), n in kept.values())
    for a, s in kept:
        (j0, _), _ = kept[a, s]
        held = occ.any(axis=tuple(b for b in range(3) if b != 2 - a))  # bricks along a holding density
        ks = slice_order(lpos, vol, a, s)
        assert not any(held[k >> OCC_SHIFT] for k in ks[:j0]) and held[ks[j0] >> OCC_SHIFT]


# ---------------------------------------------------------------- the config layer and the API

BOLT_ONLY = """
[camera]
position = [0.1, 0.5, -2.4]
look_at = [0.1, 0.5, 0.0]
width = 40
height = 32
{animation}
[[volumes]]
type = "lightning"
{keys}
"""


def bolt_config(tmp_path: Path, keys: str = "", animation: str = ""):
    from skyfire.pipelines.config import load_config
    path = tmp_path / "bolt.toml"
    path.write_text(BOLT_ONLY.format(keys=keys, animation=animation))
    return load_config(path)


def test_a_lightning_table_is_a_bolt_in_a_box_of_its_own(tmp_path):
    config = bolt_config(tmp_path, 'seed = 5\nresolution = 33\nglow_radius = 0.02\nglow_strength = 0.5\n'
                                   'glow_colour = [1.0, 1.0, 2.0]\nshutter = 0.04\nstart_time = -0.3')
    scene, _ = config.scene(1)
    vol, = scene.volumes
    splat = vol.provider
    assert isinstance(splat, SegmentSplat) and max(vol.shape) == 33
    assert (splat.glow_radius, splat.glow_strength) == (0.02, 0.5) and splat.glow_colour[2] > splat.glow_colour[0]
    bolt = Lightning(seed=5, start_time=-0.3)
    np.testing.assert_allclose(splat.emission, bolt.segments(0.0, 0.04).emission)
    # the box holds the bolt (and is the provider's); the material is a self-luminous channel
    t = bolt.tree()
    assert np.all(vol.bbox_min <= t["start"].min(0)) and np.all(vol.bbox_max >= t["end"].max(0))
    assert vol.material.blend == "add" and vol.material.emission.type == "channel" and vol.material.sigma_t == 0
    # at least a pixel of the camera wide
    pixel = 2 * np.tan(np.radians(scene.camera.fov_y) / 2) / scene.camera.height
    assert splat.radius.min() >= pixel * 2.0


@pytest.mark.parametrize("keys, problem", [
    ("bbox_min = [0, 0, 0]", "place their own box"),
    ("jaggedness = 0.5", "'jaggedness'"),
    ("glow_strength = -1.0", "'glow_strength'"),
    ("shutter = -0.1", "'shutter'"),
    ("lights_cloud = 1", "'lights_cloud'"),
    ("radius_of_glow = 1.0", "unknown key"),
])
def test_bad_lightning_keys_are_named(tmp_path, keys, problem):
    from skyfire.pipelines.config import ConfigError
    with pytest.raises(ConfigError, match=problem):
        bolt_config(tmp_path, keys)


def test_the_python_api_draws_a_bolts_segments(renderer):
    vol = Volume(BOLT.segments(PEAK), material=GLOWING)
    assert isinstance(vol.provider, SegmentSplat)
    assert renderer.render(Scene(CAM, [vol], []), RenderSettings()).rgba[..., :3].max() > 5


def test_cloud_lights_carry_the_channels_power_flash_with_it_and_need_a_cloud(tmp_path):
    from skyfire.pipelines.volume_types import LIGHT_SPACING, MAX_CLOUD_LIGHTS
    np.save(tmp_path / "density.npy", smooth_density((19, 23, 29), seed=6))
    path = tmp_path / "storm.toml"
    path.write_text(SMALL_STORM.format(lights="true") + "\n[animation]\nframes = \"1-24\"\n")
    from skyfire.pipelines.config import load_config
    config = load_config(path)
    bolt = Lightning(start=(0.0, 0.3, 0.0), target=(0.2, -1.3, -0.1), seed=4, generations=1, segment_length=0.04,
                     radius=0.06, intensity=1.0, start_time=-0.32)
    cloud_voxel = config.scene(1)[0].volumes[0].voxel_size.min()
    points = np.concatenate([bolt.tree()["start"], bolt.tree()["end"]])
    count = min(MAX_CLOUD_LIGHTS, int(np.ceil(np.linalg.norm(np.ptp(points, axis=0)) / (LIGHT_SPACING * cloud_voxel))))
    for frame in range(1, 25):
        scene, _ = config.scene(frame)
        lights = [l for l in scene.lights if isinstance(l, PointLight)]
        t = config.time(frame)
        power = (bolt.emission(t) * bolt.tree()["length"][:, None]).sum(0)
        if not power.any():  # dark: no light to sweep
            assert not lights
            continue
        assert len(lights) == count
        np.testing.assert_allclose(sum(l.intensity for l in lights), power, rtol=1e-6)
    assert any(not any(isinstance(l, PointLight) for l in config.scene(f)[0].lights) for f in range(1, 25))
    # without a cloud near it a bolt lights nothing
    assert not any(isinstance(l, PointLight) for l in bolt_config(tmp_path, "lights_cloud = true\nstart_time = -0.3")
                   .scene(1)[0].lights)
