"""The metaball splat kernel (kernels/splat.cl) against its NumPy reference."""
import numpy as np
import pytest

from skyfire.phenomena import Cloud
from skyfire.phenomena.noise import fbm_tile
from skyfire.render.gpu_scene import OCC_BRICK
from skyfire.render.reference import occupancy_reference
from skyfire.phenomena.data import Metaballs
from skyfire.render.metaballs import MetaballSplat, falloff, padded_tile
from skyfire.render.scene import Volume
from skyfire.render.splat import BRICK_Y, BRICK_Z, ROW

from .tolerances import KERNEL_VS_REFERENCE_ATOL as ATOL, KERNEL_VS_REFERENCE_RTOL as RTOL

SHAPE = (29, 41, 37)  # nz, ny, nx: no size a multiple of a brick
LO, HI = np.array([-1.0, -1.2, -0.9]), np.array([1.1, 1.0, 0.8])
TILE = fbm_tile(3, 32, 3)


@pytest.fixture(scope="module")
def gpu():
    from skyfire.render.context import GPU
    return GPU()


def noise_affine(freq=3.1, seed=0):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    lin = freq * 8 * q  # 8 tile cells per coarse cell for 3 octaves
    return np.hstack([lin, np.array([[5.3], [-2.1], [17.9]])])


def mixed_particles(n=300, seed=1):
    """Radii from a fifth of a voxel to a third of the box, some centres outside the box."""
    rng = np.random.default_rng(seed)
    p = np.zeros((n, 5), np.float32)
    p[:, :3] = rng.uniform(LO - 0.3, HI + 0.3, (n, 3))
    voxel = ((HI - LO) / SHAPE[::-1]).min()
    p[:, 3] = np.exp(rng.uniform(np.log(0.2 * voxel), np.log(0.7), n))
    p[:, 4] = rng.uniform(0.0, 2.0, n)
    return p


def balls(particles, amplitude=0.3, tile=TILE, shape=SHAPE, temperature=None, noise=None) -> MetaballSplat:
    """Metaballs of (N, 5) particles x, y, z, radius, weight (and kelvin) in the box LO, HI."""
    p = np.asarray(particles, np.float32).reshape(-1, 5)
    channels = {"density": p[:, 4]} if temperature is None else {"density": p[:, 4], "temperature": temperature}
    return MetaballSplat(Metaballs(p[:, :3], p[:, 3], channels, tile, noise_affine() if noise is None else noise,
                                   amplitude, shape, LO, HI))


def splat(gpu, grid, vol, channel="density"):
    """One channel of a fresh splat of `grid` on the device."""
    n = int(np.prod(grid.shape))
    out = gpu.empty(4 * n * len(grid.channels))
    grid.upload(gpu, vol.world_to_index(), out, {c: i * n for i, c in enumerate(grid.channels)})
    return gpu.to_host(out, (len(grid.channels),) + grid.shape)[grid.channels.index(channel)]


@pytest.mark.parametrize("amplitude, rotation", [(0.4, None), (0.0, None), (0.3, (20, -35, 50))])
def test_kernel_matches_reference(gpu, amplitude, rotation):
    p = mixed_particles()
    voxel = ((HI - LO) / SHAPE[::-1]).min()
    outside = np.any((p[:, :3] < LO) | (p[:, :3] > HI), axis=1)
    assert outside.sum() > 20 and (p[:, 3] < voxel).sum() > 20  # the cases the kernel must handle
    grid = balls(p, amplitude)
    vol = Volume(grid, LO, HI, rotation=rotation)
    ref = grid.to_arrays(vol.world_to_index())["density"]
    got = splat(gpu, grid, vol)
    assert ref.max() > 2.0 and (ref > 0).mean() > 0.3
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=ATOL)


def test_overlapping_particles_add(gpu):
    a = np.array([[0.0, 0.0, 0.0, 0.5, 1.0]], np.float32)
    b = np.array([[0.3, 0.1, -0.1, 0.4, 0.7]], np.float32)
    vol = Volume(np.zeros(SHAPE, np.float32), LO, HI)
    one = [splat(gpu, balls(x, 0.3), vol) for x in (a, b)]
    both = splat(gpu, balls(np.vstack([a, b]), 0.3), vol)
    assert ((one[0] > 0) & (one[1] > 0)).sum() > 100  # they overlap
    np.testing.assert_allclose(both, one[0] + one[1], rtol=RTOL, atol=ATOL)


def test_single_particle_profile(gpu):
    """Without noise a particle is w * F(d^2 / r^2) at every voxel centre."""
    vol = Volume(np.zeros(SHAPE, np.float32), LO, HI)
    i2w = vol.index_to_world()
    centre = i2w[:, :3] @ [18, 20, 14] + i2w[:, 3]
    grid = balls(np.array([[*centre, 0.45, 1.5]], np.float32), 0.0)
    got = splat(gpu, grid, vol)
    k, j, i = np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij")
    world = np.stack([i, j, k], -1) @ i2w[:, :3].T + i2w[:, 3]
    want = 1.5 * falloff(((world - centre) ** 2).sum(-1) / 0.45 ** 2)
    assert got[14, 20, 18] == pytest.approx(1.5, rel=1e-6)
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)


def test_upload_into_a_shared_buffer_at_an_offset(gpu):
    import pyopencl as cl

    grid = balls(mixed_particles(50), 0.2)
    vol = Volume(grid, LO, HI)
    n, offset = int(np.prod(SHAPE)), 1000
    host = np.full(offset + n + 300, -1.0, np.float32)
    buf = gpu.empty(host.nbytes)
    cl.enqueue_copy(gpu.queue, buf, host)
    grid.upload(gpu, vol.world_to_index(), buf, {"density": offset})
    back = gpu.to_host(buf, host.shape)
    assert np.all(back[:offset] == -1.0) and np.all(back[offset + n:] == -1.0)
    np.testing.assert_array_equal(back[offset:offset + n].reshape(SHAPE), splat(gpu, grid, vol))


def test_no_particles_in_the_grid_gives_zeros(gpu):
    vol = Volume(np.zeros(SHAPE, np.float32), LO, HI)
    far = np.array([[5.0, 5.0, 5.0, 0.5, 1.0]], np.float32)
    for p in (far, np.zeros((0, 5), np.float32)):
        grid = balls(p, 0.3)
        assert np.all(splat(gpu, grid, vol) == 0.0)
        assert np.all(grid.to_arrays(vol.world_to_index())["density"] == 0.0)


def test_deterministic(gpu):
    grid = balls(mixed_particles(), 0.4)
    vol = Volume(grid, LO, HI)
    np.testing.assert_array_equal(splat(gpu, grid, vol), splat(gpu, grid, vol))


def test_brick_lists_hold_every_reaching_particle_in_order(gpu):
    # the device bins per chunk of particles and writes each brick's list in particle
    # order: the lists must be sorted (the same sum every run) and hold every particle
    # whose support reaches the brick's voxels (found here in float64)
    # enough particles for every chunk to hold some
    grid = balls(mixed_particles(4000), 0.4)
    vol = Volume(grid, LO, HI)
    splat(gpu, grid, vol)
    nb = -(-np.array(SHAPE[::-1]) // [ROW, BRICK_Y, BRICK_Z])
    count = int(nb.prod())
    start = gpu.to_host(gpu.kept("splat.start", 0), (count + 1,), np.int32)
    items = gpu.to_host(gpu.kept("splat.items", 0), (start[-1],), np.int32)
    lo, hi = grid.voxel_ranges(vol.world_to_index())
    expected = [set() for _ in range(count)]
    for i in np.flatnonzero(np.all(hi >= lo, axis=1)):
        (x0, y0, z0), (x1, y1, z1) = lo[i] // [ROW, BRICK_Y, BRICK_Z], hi[i] // [ROW, BRICK_Y, BRICK_Z]
        for z in range(z0, z1 + 1):
            for y in range(y0, y1 + 1):
                for x in range(x0, x1 + 1):
                    expected[(z * nb[1] + y) * nb[0] + x].add(i)
    extra = 0
    for b in range(count):
        listed = items[start[b]:start[b + 1]]
        assert np.all(np.diff(listed) > 0)
        assert expected[b] <= set(listed.tolist())
        extra += len(listed) - len(expected[b])
    # boxes are widened by 1e-3 voxel against float32 rounding: a brick too many is rare
    assert extra <= 0.01 * start[-1]


def splat_with_occupancy(gpu, grid, vol, offset=3):
    """(density, occupancy (nbz, nby, nbx) bool) of one upload writing both, its occupancy
    at a byte offset into a buffer whose other bytes it must leave alone."""
    import pyopencl as cl

    nb = -(-np.array(grid.shape) // OCC_BRICK)
    host = np.full(offset + int(nb.prod()) + 5, 0xAB, np.uint8)
    d_occ = gpu.empty(host.nbytes)
    cl.enqueue_copy(gpu.queue, d_occ, host)
    out = gpu.empty(4 * int(np.prod(grid.shape)))
    grid.upload(gpu, vol.world_to_index(), out, {"density": 0}, occupancy=(d_occ, offset))
    rho = gpu.to_host(out, grid.shape)
    back = gpu.to_host(d_occ, host.shape, np.uint8)
    assert np.all(back[:offset] == 0xAB) and np.all(back[offset + nb.prod():] == 0xAB)
    occ = back[offset:offset + nb.prod()]
    assert set(np.unique(occ)) <= {0, 1}
    return rho, occ.reshape(nb).astype(bool)


@pytest.mark.parametrize("amplitude, rotation", [(0.4, None), (0.3, (20, -35, 50))])
def test_occupancy_written_by_the_splat_is_that_of_its_grid(gpu, amplitude, rotation):
    # the compositor's rule (occupancy_reference) applied to the very floats the splat wrote
    grid = balls(mixed_particles(40, seed=5), amplitude)
    vol = Volume(grid, LO, HI, rotation=rotation)
    rho, occ = splat_with_occupancy(gpu, grid, vol)
    expected = occupancy_reference(Volume(rho, LO, HI))
    assert expected.any() and not expected.all()
    np.testing.assert_array_equal(occ, expected)


def test_occupancy_of_single_voxels_at_brick_edges(gpu):
    # a particle smaller than a voxel at a voxel centre fills that voxel alone: at a brick's
    # first or last voxel along each axis it must set the neighbour that reads it too, and
    # in the bricks the grid's end cuts short (x 32..36 of 37, y 40 of 41, z 24..28 of 29),
    # at the edges of the splat's bricks and of the occupancy bricks inside them
    vol = Volume(np.zeros(SHAPE, np.float32), LO, HI)
    i2w = vol.index_to_world()
    radius = 0.3 * vol.voxel_size.min()
    assert ROW == 16 and BRICK_Y == 32 and BRICK_Z == 16  # the edges below
    for x in (0, 7, 8, 15, 16, 31, 32, 36):
        for y in (0, 8, 15, 31, 32, 40):
            for z in (0, 7, 15, 16, 24, 28):
                centre = i2w[:, :3] @ [x, y, z] + i2w[:, 3]
                grid = balls(np.array([[*centre, radius, 1.0]], np.float32), 0.0)
                rho, occ = splat_with_occupancy(gpu, grid, vol)
                assert np.flatnonzero(rho).tolist() == [(z * SHAPE[1] + y) * SHAPE[2] + x]
                np.testing.assert_array_equal(occ, occupancy_reference(Volume(rho, LO, HI)), err_msg=f"{x, y, z}")


def test_bricks_left_empty_are_not_rewritten_but_stay_zero(gpu):
    # the splat keeps which bricks it left without particles in its place's state, and does
    # not write them again while they stay so: a splat of a few particles after one of many
    # at the same place must still read 0 in every brick the first one filled
    vol = Volume(np.zeros(SHAPE, np.float32), LO, HI)
    many = balls(mixed_particles(300), 0.3)
    few = balls(mixed_particles(300)[:4], 0.3)
    out, state = gpu.empty(4 * int(np.prod(SHAPE))), {}
    fresh = {g: splat(gpu, g, vol) for g in (many, few)}
    for g in (few, many, few, few, many):
        g.upload(gpu, vol.world_to_index(), out, {"density": 0}, state=state)
        got = gpu.to_host(out, SHAPE)
        np.testing.assert_array_equal(got, fresh[g])
    assert (fresh[few] == 0).mean() > 0.5 and (fresh[many] > 0).mean() > 0.3


def test_padded_tile_kept_only_for_a_tile_that_cannot_change(gpu):
    # a read-only tile is padded once per place; a writable one, changed in place between
    # two splats at the same place, is padded again (the second splat sees the change)
    vol = Volume(np.zeros(SHAPE, np.float32), LO, HI)
    p = mixed_particles(300)
    out = gpu.empty(4 * int(np.prod(SHAPE)))
    fixed = TILE.copy()
    fixed.flags.writeable = False
    state = {}
    grid = balls(p, 0.4, tile=fixed)
    grid.upload(gpu, vol.world_to_index(), out, {"density": 0}, state=state)
    first = gpu.to_host(out, SHAPE)
    assert state["tile"][0] is fixed
    grid.upload(gpu, vol.world_to_index(), out, {"density": 0}, state=state)
    again = gpu.to_host(out, SHAPE)
    np.testing.assert_array_equal(again, first)
    writable, state = TILE.copy(), {}
    grid = balls(p, 0.4, tile=writable)
    grid.upload(gpu, vol.world_to_index(), out, {"density": 0}, state=state)
    before = gpu.to_host(out, SHAPE)
    assert "tile" not in state
    writable *= -1.0
    grid.upload(gpu, vol.world_to_index(), out, {"density": 0}, state=state)
    after = gpu.to_host(out, SHAPE)
    np.testing.assert_array_equal(after, splat(gpu, balls(p, 0.4, tile=-TILE), vol))
    assert np.abs(after - before).max() > 0.1


def test_renderer_keeps_a_providers_place_only_while_the_layout_holds():
    # a grid volume placed where the cloud's grid was, then the cloud back: every frame
    # as a fresh renderer renders it
    from skyfire.render import Camera, DirectionalLight, Material, Renderer, RenderSettings, Scene
    cam = Camera([0, 0, -4], [0, 0, 0], fov_y=40, width=40, height=30)
    sun = [DirectionalLight([0.3, -1, 0.5], [3, 3, 3])]
    cloud = Volume(balls(mixed_particles(300), 0.3), LO, HI,
                   Material(sigma_t=2.0))
    small = Volume(balls(mixed_particles(300)[:3], 0.3), LO, HI,
                   Material(sigma_t=2.0))
    block = Volume(np.full(SHAPE, 0.2, np.float32), LO, HI, Material(sigma_t=2.0))
    scenes = [Scene(cam, vols, sun) for vols in ([cloud], [block], [small], [small, cloud], [cloud], [small])]
    renderer = Renderer(keep_unchanged=False)
    for scene in scenes:
        np.testing.assert_array_equal(renderer.render(scene, RenderSettings()).rgba,
                                      Renderer(keep_unchanged=False).render(scene, RenderSettings()).rgba)


def test_padded_tile_repeats_the_first_layers():
    # the kernels' layout of the noise tile (kernels/noise.h): cell (i, j, k) of the padded
    # tile is cell (i mod n, j mod n, k mod n) of the tile
    t = TILE
    n = t.shape[0]
    p = padded_tile(t)
    assert p.shape == (n + 1,) * 3
    i = np.arange(n + 1) % n
    np.testing.assert_array_equal(p, t[np.ix_(i, i, i)])


def test_sheared_grid_is_rejected(gpu):
    grid = balls(mixed_particles(5), 0.0)
    w2i = np.hstack([np.array([[10.0, 3.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]]), np.zeros((3, 1))])
    with pytest.raises(ValueError, match="sheared"):
        grid.upload(gpu, w2i, gpu.empty(4 * int(np.prod(SHAPE))), {"density": 0})


def test_cloud_volume_on_the_device(gpu):
    """A generated cloud with its own noise frame (large tile offsets, drift): the device
    build equals the reference."""
    cloud = Cloud(count=1500, seed=3, bbox_min=(-1, 0, -1), bbox_max=(1, 1, 1), wind=(0.4, 0, 0),
                  noise_speed=0.3, noise_frequency=7.3)
    vol = Volume(cloud.metaballs(time=3.0, resolution=(33, 19, 27)))
    got = splat(gpu, vol.provider, vol)
    ref = vol.density_array()
    assert ref.max() > 1.0
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=ATOL)


# ---------------------------------------------------------------- the particle field (raytrace)


def test_field_is_the_splatted_density_at_voxel_centres():
    grid = balls(mixed_particles(), 0.3)
    vol = Volume(grid, LO, HI, rotation=(20, -35, 50))
    field = grid.field(vol.world_to_index())
    centres = np.moveaxis(np.indices(SHAPE)[::-1], 0, -1).astype(np.float64)
    ref = grid.to_arrays(vol.world_to_index())["density"]
    assert ref.max() > 2.0
    np.testing.assert_allclose(field.density(centres), ref, rtol=RTOL, atol=ATOL)


def test_field_bins_hold_every_particle_reaching_them_in_order():
    # each point's bin must list every particle with density at the point (found here
    # over all particles, in float64), in increasing order (the kernel sums the list in
    # order); points anywhere in the box, edges included
    grid = balls(mixed_particles(2000), 0.4)
    vol = Volume(grid, LO, HI, rotation=(10, 0, -20))
    w2i = vol.world_to_index()
    field = grid.field(w2i)
    p = np.random.default_rng(4).uniform(-0.5, np.array(SHAPE[::-1]) - 0.5, (3000, 3))
    world = (p - w2i[:, 3]) @ np.linalg.inv(w2i[:, :3]).T
    d2 = ((world[:, None, :] - grid.particles[None, :, :3]) ** 2).sum(-1)
    reach = d2 / grid.particles[:, 3].astype(np.float64) ** 2 * grid.noise_factor(world)[:, None] < 1.0
    b = np.clip(np.floor((p + 0.5) / field.bin).astype(int), 0, field.bins - 1)
    flat = (b[:, 2] * field.bins[1] + b[:, 1]) * field.bins[0] + b[:, 0]
    assert reach.sum() > 3000
    for k in range(len(p)):
        listed = field.items[field.start[flat[k]]:field.start[flat[k] + 1]]
        assert np.all(np.diff(listed) > 0)
        assert set(np.flatnonzero(reach[k])) <= set(listed.tolist())
    # a brick is occupied exactly when one of its bins lists a particle (few particles:
    # most bricks empty)
    field = balls(mixed_particles(15), 0.4).field(w2i)
    occ = field.occupancy()
    assert occ.any() and not occ.all()
    per = 8 // field.bin
    counts = np.diff(field.start).reshape(tuple(field.bins[::-1]))
    for (z, y, x), o in np.ndenumerate(occ):
        assert o == (counts[z * per:(z + 1) * per, y * per:(y + 1) * per, x * per:(x + 1) * per].sum() > 0)


def test_temperature_channel_matches_reference(gpu):
    # particles carrying kelvin: the temperature channel is their falloff-weighted mean,
    # fading where they cover less than once; the density is the same as without it
    p = mixed_particles()
    kelvin = np.random.default_rng(8).uniform(500.0, 2500.0, len(p)).astype(np.float32)
    hot = balls(p, 0.3, temperature=kelvin)
    vol = Volume(hot, LO, HI, rotation=(10, 20, -30))
    ref = hot.to_arrays(vol.world_to_index())
    assert ref["temperature"].max() > 1500 and ref["temperature"].max() <= kelvin.max()
    assert 0 < (ref["temperature"] > 0).mean() < 1
    np.testing.assert_allclose(splat(gpu, hot, vol, "temperature"), ref["temperature"], rtol=RTOL, atol=ATOL * 2500)
    np.testing.assert_allclose(splat(gpu, hot, vol), splat(gpu, balls(p, 0.3), vol), rtol=RTOL, atol=ATOL)
    # a lone particle: its own temperature at its centre, none past its radius
    lone = balls([[0.05, 0.1, 0.0, 0.5, 1.0]], 0.0, temperature=[1800.0])
    t = lone.sums_at(np.array([[0.05, 0.1, 0.0], [0.05, 0.1, 0.6]]))["temperature"]
    np.testing.assert_allclose(t, [1800.0, 0.0])
