"""Cloud generation (skyfire.phenomena): noise tile, placements, animation. NumPy only."""
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from skyfire.phenomena import PLACEMENTS, Cloud
from skyfire.phenomena.cloud import CHILD_DEPTH, SKIN, mesh_margin
from skyfire.phenomena.noise import fbm_tile, sample_tile
from skyfire.render.metaballs import falloff

BOX = dict(bbox_min=(-1.0, 0.0, -1.5), bbox_max=(2.0, 1.5, 1.5))


# -- falloff ------------------------------------------------------------------------------
def test_falloff_is_one_at_centre_zero_from_radius_and_flat_there():
    s = np.linspace(0.0, 2.0, 20001)
    f = falloff(s * s)
    assert f[0] == 1.0
    assert np.all(f[s >= 1.0] == 0.0)
    assert np.all(np.diff(f) <= 0.0)
    # C1 at the radius: value and slope vanish as s -> 1 from inside
    h = 1e-4
    slope = (falloff((1 - h) ** 2) - falloff((1 - 2 * h) ** 2)) / h
    assert falloff((1 - h) ** 2) < 1e-11 and abs(slope) < 1e-6
    # the slope elsewhere is of order one (the test above is not trivially met)
    assert abs((falloff(0.51 ** 2) - falloff(0.5 ** 2)) / 0.01) > 0.5


# -- noise --------------------------------------------------------------------------------
def test_noise_tile_is_reproducible_seeded_and_in_range():
    a, b, c = fbm_tile(7, 32, 3), fbm_tile(7, 32, 3), fbm_tile(8, 32, 3)
    assert a.dtype == np.float32 and a.shape == (32, 32, 32)
    assert np.array_equal(a, b)
    assert np.abs(a - c).mean() > 0.05
    assert np.abs(a).max() == pytest.approx(1.0) and a.min() >= -1.0
    assert Cloud(seed=3, count=50).noise_tile().shape == (64, 64, 64)


def test_noise_tile_wraps_seamlessly():
    n = 32
    t = fbm_tile(2, n, 3)
    inner = max(np.abs(np.diff(t, axis=a)).max() for a in range(3))
    seam = max(np.abs(t[-1] - t[0]).max(), np.abs(t[:, -1] - t[:, 0]).max(), np.abs(t[..., -1] - t[..., 0]).max())
    # across the seam the tile steps like between any two neighbours (a cut tile jumps ~1)
    assert seam <= inner
    rng = np.random.default_rng(0)
    u = rng.uniform(-3 * n, 3 * n, (500, 3))
    shift = rng.integers(-3, 4, (500, 3)) * n
    assert np.allclose(sample_tile(t, u), sample_tile(t, u + shift), atol=1e-12)
    # the lookup is continuous across the wrap: trilinear steps are at most the largest
    # neighbour difference times the step (a jump at the seam would break this)
    x = np.linspace(n - 0.5, n + 0.5, 101)
    line = sample_tile(t, np.column_stack([x, np.full_like(x, 3.3), np.full_like(x, 7.7)]))
    assert np.abs(np.diff(line)).max() <= inner * (x[1] - x[0]) * (1 + 1e-9)


def test_noise_tile_rejects_bad_sizes():
    with pytest.raises(ValueError, match="noise_size"):
        fbm_tile(1, 16, 4)
    with pytest.raises(ValueError, match="power of two"):
        fbm_tile(1, 48, 2)
    with pytest.raises(ValueError, match="power of two up to 128"):
        fbm_tile(1, 256, 2)
    with pytest.raises(ValueError, match="noise_octaves"):
        fbm_tile(1, 64, 0)


# -- cumulus ------------------------------------------------------------------------------
@pytest.mark.parametrize("count", [7, 1000, None])
def test_cumulus_count_and_bounds_are_exact(count):
    cloud = Cloud(count=count, seed=4, **BOX)
    p = cloud.base_particles()
    assert p.shape == ((75290 if count is None else count), 5)
    support = p[:, 3] * cloud.support_scale
    lo, hi = cloud.bbox_min, cloud.bbox_max
    assert np.all(p[:, :3] - support[:, None] >= lo - 1e-12)
    assert np.all(p[:, :3] + support[:, None] <= hi + 1e-12)
    assert np.all(p[:, 3] > 0) and np.all(p[:, 4] == cloud.weight)
    f = cloud.particles()
    assert f.dtype == np.float32 and f.shape == p.shape


def test_cumulus_has_a_flat_base_at_the_box_floor():
    cloud = Cloud(count=20000, seed=2, **BOX)
    p = cloud.base_particles()
    bottom = p[:, 1] - p[:, 3] * cloud.support_scale
    floor = cloud.bbox_min[1]
    assert bottom.min() == pytest.approx(floor, abs=1e-12)
    resting = p[np.abs(bottom - floor) < 1e-12]
    # particles of every size rest on the floor, across most of the footprint
    assert len(resting) > 0.03 * len(p)
    assert len(np.unique(resting[:, 3])) == cloud.levels
    assert np.ptp(resting[:, 0]) > 0.6 * np.ptp(p[:, 0]) and np.ptp(resting[:, 2]) > 0.6 * np.ptp(p[:, 2])


def test_cumulus_is_hierarchical_and_seeded():
    a = Cloud(count=3000, seed=5, levels=4, **BOX)
    radii, counts = np.unique(a.base_particles()[:, 3], return_counts=True)
    assert np.allclose(radii[::-1], a.level_radii())
    assert np.all(np.diff(counts[::-1]) > 0)  # more particles at every smaller size
    assert np.array_equal(a.particles(), Cloud(count=3000, seed=5, levels=4, **BOX).particles())
    assert not np.array_equal(a.particles(), Cloud(count=3000, seed=6, levels=4, **BOX).particles())


def test_cumulus_radius_too_large_for_box():
    with pytest.raises(ValueError, match="'radius'"):
        Cloud(count=100, radius=0.6, **BOX).particles()


# -- mesh ---------------------------------------------------------------------------------
def winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number (van Oosterom-Strackee solid angles): an oracle
    independent of the crossing-parity test the placement uses."""
    out = np.zeros(len(points))
    tri = mesh.triangles
    for i in range(0, len(points), 256):
        a, b, c = (tri[None, :, k, :] - points[i:i + 256, None, :] for k in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        det = np.einsum("pti,pti->pt", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("pti,pti->pt", a, b) * lc + np.einsum("pti,pti->pt", a, c) * lb \
            + np.einsum("pti,pti->pt", b, c) * la
        out[i:i + 256] = 2 * np.arctan2(det, den).sum(axis=1) / (4 * np.pi)
    return np.abs(out)


@pytest.fixture
def torus_file(tmp_path):
    path = tmp_path / "torus.obj"
    trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=40, minor_sections=20).export(path)
    return path


def test_mesh_particles_fill_the_mesh_and_stay_inside(torus_file):
    cloud = Cloud(placement="mesh", mesh=str(torus_file), count=3000, seed=1, radius=0.12, levels=3,
                  bbox_min=(-2, -1, -2), bbox_max=(2, 1, 2))
    p = cloud.base_particles()
    assert p.shape == (3000, 5)
    mesh = cloud.fitted_mesh()
    assert np.all(mesh.bounds[0] >= cloud.bbox_min) and np.all(mesh.bounds[1] <= cloud.bbox_max)
    core = np.ptp(mesh.bounds[:, 0]) / 2.7  # fitted core-circle radius (outer 1.35); axis z
    hole, tube = winding_number(mesh, np.array([[0.0, 0.0, 0.0], [core, 0.0, 0.0]]))
    assert hole < 0.01 and tube > 0.99  # the oracle tells inside from outside
    assert np.all(winding_number(mesh, p[:, :3]) > 0.5)
    # the hole of the torus stays empty, and smaller particles crowd the surface
    assert np.all(np.linalg.norm(p[:, :2], axis=1) > 0.99 * 0.65 * core)
    depth = np.hypot(np.linalg.norm(p[:, :2], axis=1) - core, p[:, 2])
    small, big = p[:, 3] == p[:, 3].min(), p[:, 3] == p[:, 3].max()
    assert small.sum() > big.sum()
    assert depth[small].mean() > depth[big].mean()  # distance from the tube's core circle
    assert np.all(p[:, :3] + cloud.support_scale * p[:, 3:4] <= cloud.bbox_max + 1e-12)
    assert np.all(p[:, :3] - cloud.support_scale * p[:, 3:4] >= cloud.bbox_min - 1e-12)


@pytest.fixture(scope="module")
def sphere_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "sphere.obj"
    trimesh.creation.icosphere(subdivisions=4).export(path)
    return path


SPHERE = dict(placement="mesh", count=4000, radius=0.15, levels=4, seed=1, bbox_min=(-1, -1, -1), bbox_max=(1, 1, 1))


@pytest.fixture(scope="module")
def sphere_cloud(sphere_file):
    """A mesh cloud in a sphere, its particles and each one's depth in the fitted sphere."""
    cloud = Cloud(mesh=str(sphere_file), **SPHERE)
    p = cloud.base_particles()
    radius = np.ptp(cloud.fitted_mesh().bounds[:, 0]) / 2
    return cloud, p, radius - np.linalg.norm(p[:, :3], axis=1)


def test_mesh_grows_each_level_on_the_surfaces_of_the_one_before(sphere_cloud):
    from scipy.spatial import cKDTree
    cloud, p, depth = sphere_cloud
    radii = cloud.level_radii()
    assert np.array_equal(np.unique(p[:, 3])[::-1], radii)
    h = 2 * np.ptp(cloud.fitted_mesh().bounds[:, 0]) / 96  # the depth map's accuracy (MESH_VOXELS)
    for parent, r in zip(radii[:-1], radii[1:]):
        d, _ = cKDTree(p[p[:, 3] == parent, :3]).query(p[p[:, 3] == r, :3])
        # on a parent's surface: within its child distance, most beyond CHILD_DEPTH[0]
        # (the nearest centre may be another parent's), none far from all parents
        assert d.max() <= CHILD_DEPTH[1] * parent * (1 + 1e-9)
        assert np.mean(d >= CHILD_DEPTH[0] * parent) > 0.7
        # cauliflower on the surface, not hidden inside the body
        child = depth[p[:, 3] == r]
        assert child.min() >= 0 and child.max() <= SKIN * parent + h


def assert_body_fills_the_sphere(cloud, p, depth, r0):
    """The particles of radius r0 touch the surface of the fitted sphere from inside and
    fill it: a jittered grid of cells r0 wide leaves every point deep inside within a
    cell's diagonal of a centre."""
    from scipy.spatial import cKDTree
    body = p[:, 3] == r0
    assert depth[body].min() >= r0 * (1 - 0.1) and depth[body].min() < 1.1 * r0
    rng = np.random.default_rng(0)
    radius = np.ptp(cloud.fitted_mesh().bounds[:, 0]) / 2
    q = rng.normal(size=(2000, 3))
    q *= (rng.random(2000) ** (1 / 3) * (radius - 1.5 * r0) / np.linalg.norm(q, axis=1))[:, None]
    d, _ = cKDTree(p[body, :3]).query(q)
    assert d.max() <= np.sqrt(3) * r0


def test_mesh_body_is_the_largest_particles_filling_it_to_the_surface(sphere_cloud):
    cloud, p, depth = sphere_cloud
    assert_body_fills_the_sphere(cloud, p, depth, cloud.level_radii()[0])
    # billows of every size at the surface: a good part of each level's supports cross it
    k = cloud.support_scale
    for r in cloud.level_radii():
        assert np.mean(depth[p[:, 3] == r] < k * r) > 0.2, r


def test_mesh_level_counts_grow_like_the_cumulus(sphere_cloud):
    cloud, p, _ = sphere_cloud
    counts = np.array([np.sum(p[:, 3] == r) for r in cloud.level_radii()])
    assert counts.sum() == SPHERE["count"]
    # after the body, each level has radius_ratio**-3 times the particles of the one before
    assert np.allclose(counts[2:] / counts[1:-1], cloud.radius_ratio ** -3, rtol=0.1)


def test_mesh_supports_stay_in_the_box_and_within_the_margin_of_the_mesh(sphere_cloud):
    cloud, p, depth = sphere_cloud
    k = cloud.support_scale
    assert np.all(p[:, :3] - k * p[:, 3:4] >= cloud.bbox_min - 1e-12)
    assert np.all(p[:, :3] + k * p[:, 3:4] <= cloud.bbox_max + 1e-12)
    assert np.max(k * p[:, 3] - depth) <= mesh_margin(cloud) + 1e-12


def test_mesh_too_thin_for_the_largest_particles_starts_with_smaller_ones(sphere_file):
    # radii 0.85, 0.17, 0.034; the fitted sphere's radius is about 0.70
    kw = {**SPHERE, "radius": 0.85, "radius_ratio": 0.2, "levels": 3, "count": 1000}
    cloud = Cloud(mesh=str(sphere_file), **kw)
    p = cloud.base_particles()
    assert len(p) == 1000
    assert np.array_equal(np.unique(p[:, 3])[::-1], cloud.level_radii()[1:])
    radius = np.ptp(cloud.fitted_mesh().bounds[:, 0]) / 2
    assert_body_fills_the_sphere(cloud, p, radius - np.linalg.norm(p[:, :3], axis=1), cloud.level_radii()[1])
    with pytest.raises(ValueError, match=r"'mesh' .*sphere\.obj is too thin for particles of radius"):
        Cloud(mesh=str(sphere_file), **{**kw, "radius": 0.9, "radius_ratio": 0.5, "levels": 2}).base_particles()
    with pytest.raises(ValueError, match=r"'count' \(2\) must be at least 'levels' \(3\)"):
        Cloud(mesh=str(sphere_file), **{**kw, "count": 2}).base_particles()


def test_mesh_is_seeded(sphere_file):
    kw = {**SPHERE, "count": 800, "levels": 2}
    a = Cloud(mesh=str(sphere_file), **kw).particles()
    assert np.array_equal(a, Cloud(mesh=str(sphere_file), **kw).particles())
    assert not np.array_equal(a, Cloud(mesh=str(sphere_file), **{**kw, "seed": 2}).particles())


def _open_torus(tmp_path, removed):
    mesh = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=24, minor_sections=12)
    keep = np.ones(len(mesh.faces), bool)
    keep[removed] = False
    path = tmp_path / "open.obj"
    trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False).export(path)
    return path


def test_mesh_with_a_small_hole_is_repaired_with_a_warning(tmp_path):
    path = _open_torus(tmp_path, [5])
    cloud = Cloud(placement="mesh", mesh=str(path), count=500, radius=0.1, levels=2,
                  bbox_min=(-2, -1, -2), bbox_max=(2, 1, 2))
    with pytest.warns(UserWarning, match=r"open\.obj.*fill_holes"):
        p = cloud.base_particles()
    assert len(p) == 500


def test_mesh_with_a_large_hole_is_rejected_naming_the_file(tmp_path):
    path = _open_torus(tmp_path, np.arange(0, 60))
    cloud = Cloud(placement="mesh", mesh=str(path), count=500, bbox_min=(-2, -1, -2), bbox_max=(2, 1, 2))
    with pytest.raises(ValueError, match=r"'mesh' .*open\.obj is not watertight"):
        cloud.base_particles()


def test_mesh_file_missing():
    with pytest.raises(ValueError, match="'mesh' no such file: .*nowhere.obj"):
        Cloud(placement="mesh", mesh="/nowhere.obj", count=10).base_particles()


# -- file ---------------------------------------------------------------------------------
def test_file_placement_reads_npy_and_npz(tmp_path):
    p = np.array([[0.1, 0.2, 0.3, 0.2, 1.0], [0.0, 0.5, 0.0, 0.1, 0.5]])
    np.save(tmp_path / "p.npy", p)
    np.savez(tmp_path / "p.npz", particles=p, other=np.zeros(3))
    for name in ("p.npy", "p.npz"):
        cloud = Cloud(placement="file", file=str(tmp_path / name))
        assert np.array_equal(cloud.particles(), p.astype(np.float32))


@pytest.mark.parametrize("data, message", [
    (np.zeros((4, 4)), r"\(N, 5\)"),
    (np.array([[0, 0, 0, np.nan, 1.0]]), "NaN"),
    (np.array([[0, 0, 0, 0.0, 1.0]]), "radius must be > 0; rows \\[0\\]"),
    (np.array([[0, 0, 0, 0.1, 1.0], [0, 0, 0, 0.1, -1.0]]), "weight must be >= 0; rows \\[1\\]"),
    (np.array([["a"] * 5]), "numbers"),
])
def test_file_placement_validation_names_the_file(tmp_path, data, message):
    path = tmp_path / "bad.npy"
    np.save(path, data)
    with pytest.raises(ValueError, match=r"'file' .*bad\.npy.*" + message):
        Cloud(placement="file", file=str(path)).particles()


def test_file_placement_other_errors(tmp_path):
    np.savez(tmp_path / "two.npz", a=np.ones((1, 5)), b=np.ones((1, 5)))
    with pytest.raises(ValueError, match=r"two\.npz: holds \['a', 'b'\]"):
        Cloud(placement="file", file=str(tmp_path / "two.npz")).particles()
    np.save(tmp_path / "one.npy", np.ones((3, 5)))
    with pytest.raises(ValueError, match=r"one\.npy holds 3 particles, but 'count' is 4"):
        Cloud(placement="file", file=str(tmp_path / "one.npy"), count=4).particles()
    with pytest.raises(ValueError, match="'file' no such file"):
        Cloud(placement="file", file=str(tmp_path / "none.npy")).particles()


# -- animation ----------------------------------------------------------------------------
def test_frames_are_pure_functions_of_time():
    kw = dict(count=400, wind=(0.3, 0.0, -0.1), noise_speed=0.2, growth=0.1, **BOX)
    a, b = Cloud(**kw), Cloud(**kw)
    assert np.array_equal(a.particles(1.5), b.particles(1.5))
    assert np.array_equal(a.particles(1.5), a.particles(1.5))
    assert np.array_equal(a.noise_to_tile(2.0), b.noise_to_tile(2.0))
    a.particles(7.0)  # no state carried to the next frame
    assert np.array_equal(a.particles(1.5), b.particles(1.5))


def test_wind_moves_growth_scales_noise_evolves():
    cloud = Cloud(count=300, wind=(0.3, 0.05, -0.2), noise_speed=0.4, growth=0.1, **BOX)
    p0, p = cloud.particles(0.0), cloud.particles(2.5)
    assert np.allclose(p[:, :3] - p0[:, :3], np.array([0.3, 0.05, -0.2]) * 2.5, atol=1e-6)
    assert np.allclose(p[:, 3], p0[:, 3] * np.exp(0.25), rtol=1e-6)
    # a point moving with the particles sees the noise move at noise_speed (rising)
    m0, m = cloud.noise_to_tile(0.0), cloud.noise_to_tile(2.5)
    x = np.array([0.2, 0.4, 0.1])
    moved = x + cloud.wind * 2.5
    assert np.allclose(m[:, :3] @ (moved + [0, 0.4 * 2.5, 0]) + m[:, 3], m0[:, :3] @ x + m0[:, 3])
    balls = cloud.metaballs(2.5, resolution=16)
    assert np.allclose(balls.bbox_min, cloud.bbox_min + cloud.wind * 2.5)
    assert np.allclose(balls.bbox_max, cloud.bbox_max + cloud.wind * 2.5)


def test_still_cloud_is_the_same_at_every_time():
    cloud = Cloud(count=200, **BOX)
    assert np.array_equal(cloud.particles(0.0), cloud.particles(9.0))


# -- parameters ---------------------------------------------------------------------------
def test_resolution_to_grid_shape():
    cloud = Cloud(count=10, **BOX)  # box 3 x 1.5 x 3
    assert cloud.grid_shape(64) == (64, 32, 64)
    assert cloud.grid_shape([10, 20, 30]) == (30, 20, 10)
    with pytest.raises(ValueError, match="'resolution'"):
        cloud.grid_shape([10, 20])
    with pytest.raises(ValueError, match="'resolution'"):
        cloud.grid_shape(2.5)


@pytest.mark.parametrize("kw, key", [
    (dict(placement="sphere"), "placement"), (dict(count=0), "count"), (dict(noise_amplitude=1.0), "noise_amplitude"),
    (dict(radius_ratio=1.0), "radius_ratio"), (dict(wind=(1, 2)), "wind"), (dict(mesh="a.obj"), "mesh"),
    (dict(placement="file"), "file"), (dict(bbox_max=(-2, 1, 1)), "box"), (dict(noise_frequency=-1.0), "noise_frequency"),
])
def test_bad_parameters_name_the_key(kw, key):
    with pytest.raises(ValueError, match=key):
        Cloud(**kw)


def test_registry_and_keys():
    assert set(PLACEMENTS) == {"cumulus", "mesh", "file"}
    assert {"placement", "count", "seed", "bbox_min", "wind", "noise_speed", "growth"} <= set(Cloud.keys())


def test_phenomena_import_nothing_of_the_renderer():
    # data flows one way: phenomena make plain data, the renderer (render/) turns it into
    # channels; a cloud's grid built on the host needs no OpenCL
    code = ("import sys; from skyfire.phenomena import Cloud; "
            "b = Cloud(count=50).metaballs(0.0, resolution=8); "
            "assert not [m for m in sys.modules if m.startswith('skyfire.render')], 'render imported'; "
            "from skyfire.render import Volume; v = Volume(b); v.arrays(); "
            "assert 'pyopencl' not in sys.modules, 'pyopencl imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("placement", ["cumulus", "mesh"])
def test_generated_particles_are_in_spatial_order(placement, sphere_file):
    # morton_order: neighbours in the array are neighbours in space (what makes the splat's
    # reads and atomics local), and the order is a permutation of the placement's particles
    mesh = dict(placement="mesh", mesh=str(sphere_file)) if placement == "mesh" else {}
    p = Cloud(count=3000, seed=5, levels=4, **mesh, **BOX).particles()
    step = np.linalg.norm(np.diff(p[:, :3], axis=0), axis=1).mean()
    shuffled = p[np.random.default_rng(0).permutation(len(p))]
    assert step < 0.2 * np.linalg.norm(np.diff(shuffled[:, :3], axis=0), axis=1).mean()
