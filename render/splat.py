"""Owner of kernels/splat.cl: metaball particles (render/metaballs.py) splatted into a
volume's channels on the device.

The kernel (kernels/splat.cl) gathers: the grid is cut into bricks of ROW x BRICK_Y x
BRICK_Z voxels (kernels/bins.h, the binning and brick writing the segment splat shares:
brick_lists, occupancy_target, zero_bricks); per particle, the device finds the box of bricks its support reaches
(widened by a thousandth of a voxel against float32 rounding: a brick too many costs
nothing, the rows are clipped to the support again) and lists per brick the particles
whose box holds it, in particle order (a count per chunk of particles, a prefix sum and a
fill; no atomics, and the same lists every run); one work-item owns a brick, accumulates
its rows of ROW voxels in private memory while looping over its list (visiting only the
rows of each particle's support box, and in each row the window of 4 voxels its support
fits in or the 8-voxel windows it reaches), and writes every voxel once: the same floats
added in the same order every run.
The noise factor 1 / (1 + a n)^2 is computed once per voxel, and only in rows that some
particle reaches.
"""
from __future__ import annotations

import numpy as np

from .context import round_up
from .gpu_scene import OCC_BRICK
from .metaballs import split_affine, voxel_sizes

ROW = 16          # voxels per work-item along x: one float16 (kernels/splat.cl)
# rows per brick along y and z (multiples of OCC_BRICK), one work-item per brick: the
# fastest shape on the cumulus (docs/pocl-notes.md, section 1)
BRICK_Y = 32
BRICK_Z = 16
# the same where particles carry temperature: three rows of sums per voxel, so smaller
# bricks keep a work-item's rows in the caches
HOT_BRICK = (16, 16)
SPLAT_FILE = "splat.cl"
SPLAT_KERNELS = ("splat_pad_tile", "splat_count", "splat_metaballs")  # and the binning (brick_lists)
# chunks of particles binned apart per compute unit: enough for PoCL to balance its
# threads, few enough that the per-brick sum over chunks stays small
CHUNKS_PER_UNIT = 8


def brick_lists(gpu, name: str, program: str, defines: dict, count: int, nb: np.ndarray, boxes, counting):
    """Bin `count` primitives into the bricks (kernels/bins.h) of program `program` built
    with `defines`: ``counting(chunks, chunk, hist)`` enqueues the program's count kernel
    (each primitive's brick box into `boxes` as FOR_BRICKS's, and its count into chunk
    g's histogram), then the offsets, the scan and the fill. nb : (3,) bricks along x, y,
    z. Buffers are kept under `name`. Returns the list starts ((bricks + 1,) int32) and
    items, on the device; waits once, for the pair count (the items' size)."""
    import pyopencl as cl
    k_offsets, k_scan, k_fill = (gpu.kernel(program, k, defines) for k in ("splat_offsets", "splat_scan", "splat_fill"))
    bricks = int(np.prod(nb))
    chunks = CHUNKS_PER_UNIT * gpu.device.max_compute_units
    chunk = np.int32(-(-count // chunks))
    hist, counts = gpu.kept(f"{name}.hist", 4 * chunks * bricks), gpu.kept(f"{name}.count", 4 * bricks)
    start = gpu.kept(f"{name}.start", 4 * (bricks + 1))
    q = gpu.queue
    cl.enqueue_fill_buffer(q, hist, np.int32(0), 0, 4 * chunks * bricks)
    if count:
        counting(chunks, chunk, hist)
    k_offsets(q, (round_up(bricks, 64),), (64,), hist, np.int32(chunks), np.int32(bricks), counts)
    k_scan(q, (1,), (1,), counts, np.int32(bricks), start)
    pairs = np.zeros(1, np.int32)
    cl.enqueue_copy(q, pairs, start, src_offset=4 * bricks)  # waits
    items = gpu.kept(f"{name}.items", 4 * max(int(pairs[0]), 1))
    if count:
        k_fill(q, (chunks,), (1,), boxes, np.int32(count), chunk, hist, start, items,
               np.array([*nb, 0], np.int32))
    return start, items


def occupancy_target(gpu, occupancy, dims: np.ndarray):
    """Where a splat marks the grid's occupancy: (buffer, byte offset, (4,) int32 bricks
    along x, y, z), zeroed first; with occupancy None, a scratch byte and no bricks."""
    import pyopencl as cl
    if occupancy is None:
        return gpu.kept("splat.no_occupancy", 4), 0, np.zeros(4, np.int32)
    (d_occ, offset), nocc = occupancy, np.array([*-(-dims[:3] // OCC_BRICK), 0], np.int32)
    cl.enqueue_fill_buffer(gpu.queue, d_occ, np.uint8(0), offset, int(nocc[:3].prod()))
    return d_occ, offset, nocc


def zero_bricks(gpu, state, layout, bricks: int, name: str):
    """A byte per brick the splat sets where it left a brick all zeros, and whether it
    says so of the output as it is now (the last splat at this place, ``state``
    (ChannelProvider.upload), had the same brick `layout`): such bricks are not written
    again. Kept in `state`, or without one under `name` (never known)."""
    held = None if state is None else state.get("zero_bricks")
    known = held is not None and held[0] == layout
    d_zeros = held[1] if known else gpu.empty(bricks) if state is not None else gpu.kept(name, bricks)
    if state is not None:
        state["zero_bricks"] = (layout, d_zeros)  # true once this splat has run
    return d_zeros, known


def splat(gpu, balls, world_to_index: np.ndarray, out, offsets: dict, occupancy=None, state=None):
    """Splat metaballs (render/metaballs.py, MetaballSplat) into the float buffer `out` on
    the device: the density from float index offsets["density"] on, nz*ny*nx float32 (x
    fastest), and where the particles carry kelvin the temperature from
    offsets["temperature"] on. occupancy : None, or (buffer, byte offset) where the grid's
    occupancy goes, (nbz, nby, nbx) uint8 over bricks of OCC_BRICK voxels
    (ChannelProvider.writes_occupancy). state : None, or the dict of this place of ``out``
    (ChannelProvider.upload): it keeps which bricks the last splat there left without
    particles, all zeros, and those still without any are not written again. Enqueued, but
    for one wait on the binning's pair count (the size of the brick lists)."""
    import pyopencl as cl

    lin, _ = split_affine(world_to_index)
    voxel = np.array([*voxel_sizes(lin), 0], np.float32)
    nz, ny, nx = balls.shape
    n = balls.tile.shape[0]
    rows = balls.index_to_tile(world_to_index)
    w2i = np.asarray(world_to_index, np.float32)
    # a sphere of radius R spans R * |row k of the linear part| voxels along index axis k
    reach = np.array([*np.linalg.norm(lin, axis=1), 0], np.float32)
    dims = np.array([nx, ny, nz, 0], np.int32)
    m = len(balls.particles)
    temps = balls.temperature
    by, bz = (BRICK_Y, BRICK_Z) if temps is None else HOT_BRICK
    nb = -(-dims[:3] // [ROW, by, bz])
    nb4 = np.array([*nb, 0], np.int32)
    defines = {"BRICK_Y": by, "BRICK_Z": bz, "TEMPERATURE": int(temps is not None)}
    k_pad, k_count, k_splat = (gpu.kernel(SPLAT_FILE, name, defines) for name in SPLAT_KERNELS)
    records, boxes = gpu.kept("splat.records", 32 * max(m, 1)), gpu.kept("splat.boxes", 32 * max(m, 1))
    # the input buffers must stay referenced until enqueued: set_args does not keep them
    d_particles = gpu.wrap(balls.particles if m else np.zeros((1, 5), np.float32))
    q = gpu.queue
    # the tile as the kernels read it, padded on the device (faster than NumPy's pad);
    # kept in the place's state for a tile that cannot change (read-only, its own
    # memory: a Cloud's, the same array every frame)
    shift, side = np.int32(n.bit_length() - 1), n + 1
    fixed = not balls.tile.flags.writeable and balls.tile.base is None
    keep = fixed and state is not None
    held = state.get("tile") if keep else None
    if held is not None and held[0] is balls.tile:
        d_padded = held[1]
    else:
        d_padded = gpu.empty(4 * side ** 3) if keep else gpu.kept("splat.tile", 4 * side ** 3)
        d_tile = gpu.wrap(balls.tile)
        k_pad(q, (side,) * 3, gpu.rows((side,) * 3), d_tile, shift, d_padded)
        if keep:
            state["tile"] = (balls.tile, d_padded)

    def counting(chunks, chunk, hist):
        k_count(q, (chunks,), (1,), d_particles, np.int32(m), chunk, w2i[0], w2i[1], w2i[2], reach, voxel,
                np.float32(balls.amplitude), dims, nb4, records, boxes, hist)

    start, items = brick_lists(gpu, "splat", SPLAT_FILE, defines, m, nb, boxes, counting)
    d_occ, occ_offset, nocc = occupancy_target(gpu, occupancy, dims)
    # which bricks the last splat at this place (a grid of this shape) left empty
    d_zeros, known = zero_bricks(gpu, state, (balls.shape, by, bz), int(nb.prod()), "splat.zeros")
    d_temps = gpu.wrap(temps if temps is not None and m else np.zeros(1, np.float32))
    k_splat.set_args(out, np.int32(offsets["density"]), np.int32(offsets.get("temperature", 0)), d_temps, records,
                     start, items, d_padded, shift, rows[0], rows[1], rows[2], np.float32(balls.amplitude), voxel,
                     dims, nb4[:2].copy(), d_occ, np.int32(occ_offset), nocc, d_zeros, np.int32(known))
    # one work-item per brick, no local cooperation; a fixed local size means one JIT
    # for every grid size
    cl.enqueue_nd_range_kernel(q, k_splat, tuple(int(b) for b in nb), (1, 1, 1))
