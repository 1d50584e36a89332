"""The explosion generator (skyfire.phenomena.explosion): growth, cooling, soot, the flow,
determinism, the plain data it hands the renderer. NumPy only."""
import ast
from pathlib import Path

import numpy as np
import pytest

from skyfire.phenomena.data import Metaballs
from skyfire.phenomena.explosion import COLUMNS, DEFAULT_COUNT, OVERLAP, Explosion, soot_formed
from skyfire.phenomena.fuels import Fuel, fuel

from .tolerances import DIVERGENCE_FD_RTOL, VOLUME_PRESERVING_ATOL

TIMES = np.array([0.0, 0.05, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 4.5])


@pytest.fixture(scope="module")
def boom():
    return Explosion(count=3000, seed=5, centre=(1.0, 2.0, -0.5), radius=2.0)


def columns(p):
    return dict(zip(COLUMNS, p.T))


def test_defaults_are_the_papers_row_and_keys_are_the_fields():
    e = Explosion()
    assert e.count == DEFAULT_COUNT == 13896
    assert e.particles(0.5).shape == (13896, 6)
    assert Explosion.keys()[:3] == ("count", "seed", "centre") and "fuel_file" in Explosion.keys()


def test_fireball_grows_rises_and_its_peak_temperature_falls(boom):
    r = boom.fireball_radius(TIMES)
    assert np.all(np.diff(r) > 0)
    assert r[0] == pytest.approx(0.05 * boom.radius) and r[-1] > boom.radius
    peak = np.array([boom.peak_temperature(t) for t in TIMES])
    assert np.all(np.diff(peak) < 0)
    assert peak[0] == boom.core_temperature
    # the particles themselves: their spread about their centroid follows R(t), their
    # centroid rises, the hottest of them is the peak
    spread, height = [], []
    for t, pk in zip(TIMES, peak):
        p = columns(boom.particles(t).astype(np.float64))
        c = np.column_stack([p["x"], p["y"], p["z"]])
        spread.append(np.sqrt(((c - c.mean(axis=0)) ** 2).sum(axis=1).mean()))
        height.append(c[:, 1].mean())
        assert p["temperature"].max() == pytest.approx(pk, rel=1e-6)
    assert np.all(np.diff(spread) > 0) and np.all(np.diff(height[2:]) > 0)
    # uniform in a ball of radius R has RMS radius sqrt(3/5) R; turbulence and the spread
    # of the cooler gas widen it a little
    ratio = np.array(spread) / (np.sqrt(0.6) * r)
    assert np.all((ratio > 0.9) & (ratio < 1.4)), ratio


def test_each_particle_cools_and_the_edges_are_cooler(boom):
    xi = boom._xi
    q = np.linalg.norm(xi, axis=1)
    previous = None
    for t in TIMES:
        _, _, temperature, _ = boom._state(t)
        if previous is not None:
            assert np.all(temperature < previous)
        previous = temperature
        core, edge = temperature[q < 0.4].mean(), temperature[q > 0.9].mean()
        assert edge < core - 200.0, t
    # the temperatures a person sees: a hot core early, cooler edges, about 1070 K at the
    # end of the duration (1/e of the excess over the air)
    early = boom._state(0.1)[2]
    assert early.max() > 2200.0 and np.median(early[q > 0.9]) < 1800.0
    late = boom._state(boom.duration)[2]
    assert late.max() == pytest.approx(300.0 + 2100.0 / np.e, rel=0.01)
    assert np.median(boom._state(0.5 * boom.duration)[2][q > 0.9]) < 1000.0


def test_soot_appears_where_and_as_the_gas_cools(boom):
    mass = []
    for t in TIMES[1:]:
        p = columns(boom.particles(t).astype(np.float64))
        hot, cool = p["temperature"] > 1900.0, p["temperature"] < 1300.0
        if hot.any() and cool.any():
            assert p["soot"][cool].mean() > 2.0 * p["soot"][hot].mean(), t
        mass.append(np.sum(p["soot"] * p["radius"] ** 3))  # peak density times volume
    assert np.all(np.diff(mass) > 0)


def test_soot_once_formed_is_kept():
    # a yield that peaks in the middle: cooling past the peak keeps the peak's soot
    f = Fuel("peaked", [800.0, 1200.0, 1500.0, 2000.0], np.ones((4, 3)), [0.1, 0.9, 0.2, 0.4], 800.0)
    t = np.linspace(500.0, 2500.0, 4001)
    got = soot_formed(f, t)
    brute = np.maximum.accumulate(f.soot(t)[::-1])[::-1]  # the largest yield at or above each t
    np.testing.assert_allclose(got, brute, atol=1e-12)
    assert got[t < 1200.0].min() == pytest.approx(0.9)
    np.testing.assert_allclose(soot_formed(fuel("hydrocarbon"), t), fuel("hydrocarbon").soot(t))


def test_turbulence_is_divergence_free(boom):
    rng = np.random.default_rng(2)
    y = rng.uniform(-1.2, 1.2, (400, 3))
    h = 1e-4
    grad = np.stack([(boom.turbulence_velocity(y + h * e, 0.7) - boom.turbulence_velocity(y - h * e, 0.7)) / (2 * h)
                     for e in np.eye(3)], axis=-1)  # grad[:, i, j] = d u_i / d y_j
    divergence = np.trace(grad, axis1=1, axis2=2)
    scale = np.abs(grad).mean()
    assert scale > 1.0  # a field that moves things
    assert np.abs(divergence).max() < DIVERGENCE_FD_RTOL * scale
    u = boom.turbulence_velocity(rng.uniform(-50, 50, (20000, 3)), 0.0)
    assert np.sqrt((u ** 2).sum(axis=1).mean()) == pytest.approx(1.0, rel=0.05)


def test_roll_keeps_volume_and_turns_up_through_the_middle(boom):
    rng = np.random.default_rng(3)
    y = rng.uniform(-1.2, 1.2, (2000, 3))
    h = 1e-6
    jac = np.stack([(boom.roll_map(y + h * e, 1.3) - boom.roll_map(y - h * e, 1.3)) / (2 * h) for e in np.eye(3)],
                   axis=-1)
    assert np.abs(np.linalg.det(jac) - 1.0).max() < VOLUME_PRESERVING_ATOL
    moved = np.linalg.norm(boom.roll_map(y, 1.3) - y, axis=1)
    assert moved.max() > 0.15 and np.allclose(boom.roll_map(y, 0.0), y, rtol=0, atol=1e-15)
    # a vortex ring: up inside the ring, out over the top, in under the bottom
    d = boom.roll_map(np.array([[0.3, 0.1, 0.0], [0.0, 0.1, 0.3], [0.77, 0.5, 0.0], [0.77, -0.3, 0.0]]), 0.2)
    d -= [[0.3, 0.1, 0.0], [0.0, 0.1, 0.3], [0.77, 0.5, 0.0], [0.77, -0.3, 0.0]]
    assert d[0, 1] > 0 and d[1, 1] > 0 and d[2, 0] > 0 and d[3, 0] < 0


def test_frames_are_seeded_pure_functions_of_time():
    a, b, c = Explosion(count=800, seed=7), Explosion(count=800, seed=7), Explosion(count=800, seed=8)
    first = a.particles(1.25)
    a.particles(0.3), a.particles(2.0)
    assert np.array_equal(a.particles(1.25), first)
    assert np.array_equal(b.particles(1.25), first)
    ma, mb = a.metaballs(1.25, 32), b.metaballs(1.25, 32)
    for name in ("centres", "radius", "noise_tile", "noise_to_tile", "bbox_min", "bbox_max"):
        assert np.array_equal(getattr(ma, name), getattr(mb, name))
    assert all(np.array_equal(ma.channels[k], mb.channels[k]) for k in ma.channels)
    other = c.particles(1.25)
    assert np.abs(np.sort(other[:, 4]) - np.sort(first[:, 4])).max() > 10.0
    assert np.abs(other[:, :3].mean(axis=0) - first[:, :3].mean(axis=0)).max() < 0.2  # the same fireball
    assert not np.array_equal(c.noise_tile(), a.noise_tile())
    # frames move smoothly: 1/240 s apart the particles barely move (in label order)
    s0, s1 = a._state(1.0)[0], a._state(1.0 + 1 / 240)[0]
    assert np.abs(s1 - s0).max() < 0.05 * a.radius


def test_particles_come_in_z_order(boom):
    p = boom.particles(1.0)[:, :3].astype(np.float64)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1).mean()
    shuffled = p[np.random.default_rng(0).permutation(len(p))]
    assert step < 0.25 * np.linalg.norm(np.diff(shuffled, axis=0), axis=1).mean()


@pytest.mark.parametrize("resolution, shape", [(48, (48, 48, 48)), ([20, 30, 40], (40, 30, 20))])
def test_metaballs_hold_every_support_on_cubic_voxels(boom, resolution, shape):
    sizes = []
    for t in (0.0, 0.3, 2.5):
        m = boom.metaballs(t, resolution)
        assert isinstance(m, Metaballs) and m.shape == shape
        assert set(m.channels) == {"density", "temperature"}
        assert m.channels["temperature"].min() > boom.ambient_temperature and m.channels["density"].min() >= 0
        reach = (m.radius * (1.0 + m.noise_amplitude))[:, None].astype(np.float64)
        assert np.all(m.centres - reach >= m.bbox_min) and np.all(m.centres + reach <= m.bbox_max)
        voxel = (m.bbox_max - m.bbox_min) / np.array(shape[::-1])
        np.testing.assert_allclose(voxel, voxel[0], rtol=1e-12)
        lo, hi = (m.centres - reach).min(axis=0), (m.centres + reach).max(axis=0)
        assert np.max((hi - lo) / (m.bbox_max - m.bbox_min)) == pytest.approx(1.0, rel=1e-5)  # tight on an axis
        sizes.append(np.prod(m.bbox_max - m.bbox_min))
        assert m.noise_tile is boom.noise_tile() and not m.noise_tile.flags.writeable
    assert np.all(np.diff(sizes) > 0)  # the box grows with the fireball


def test_noise_rides_with_the_fireball(boom):
    # a point at a fixed place in the fireball's frame keeps its noise cell
    u = []
    for t in (0.5, 2.0):
        m = boom.noise_to_tile(t)
        x = boom.centre + boom.rise(t) * np.array([0.0, 1.0, 0.0]) + boom.fireball_radius(t) * np.array([0.3, -0.2, 0.5])
        u.append(m[:, :3] @ x + m[:, 3])
    np.testing.assert_allclose(u[0], u[1], rtol=1e-9)


def test_bad_parameters_are_named(tmp_path):
    for kwargs, message in [({"count": 0}, "'count'"), ({"seed": -1}, "'seed'"), ({"radius": 0.0}, "'radius'"),
                            ({"duration": -1.0}, "'duration'"), ({"soot": -1.0}, "'soot'"),
                            ({"centre": (0, 1)}, "'centre'"), ({"rise_speed": np.nan}, "'rise_speed'"),
                            ({"core_temperature": 250.0}, "'core_temperature' must exceed 'ambient_temperature'"),
                            ({"noise_amplitude": 1.0}, "'noise_amplitude'"), ({"fuel": "wood"}, "'fuel'"),
                            ({"fuel": "custom"}, "'fuel_file'"), ({"noise_size": 48}, "noise_size")]:
        with pytest.raises(ValueError, match=message):
            Explosion(**{"count": 10, **kwargs})
    e = Explosion(count=10)
    with pytest.raises(ValueError, match="time"):
        e.particles(-1.0)
    with pytest.raises(ValueError, match="'resolution'"):
        e.metaballs(1.0, [10, 10])
    path = tmp_path / "f.csv"
    path.write_text("900,0,0,0,1\n1500,1,1,1,0.5\n")
    assert Explosion(count=10, fuel="custom", fuel_file=str(path)).fuel_model.ignition == 900.0


def test_phenomena_modules_import_nothing_from_render():
    root = Path(__file__).parents[1] / "phenomena"
    for name in ("explosion.py", "fuels.py"):
        tree = ast.parse((root / name).read_text())
        modules = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        modules += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        assert not any("render" in m for m in modules), name


def test_soot_is_the_density_of_the_splatted_field():
    # at t = 0 (no spread yet) the falloffs summed inside the fireball average OVERLAP, so a
    # particle's peak soot / OVERLAP * yield makes a field of density soot * yield there
    e = Explosion(seed=2)
    p = columns(e.particles(0.0).astype(np.float64))
    c = np.column_stack([p["x"], p["y"], p["z"]])
    rng = np.random.default_rng(4)
    d = rng.normal(size=(200, 3))
    x = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.random((200, 1)) ** (1 / 3) * 0.5 * e.fireball_radius(0.0)
    q = ((x[:, None, :] - c[None]) ** 2).sum(axis=-1) / p["radius"] ** 2
    falloff = np.where(q < 1.0, (1.0 - q) ** 3, 0.0)
    assert (falloff.sum(axis=1) / OVERLAP).mean() == pytest.approx(1.0, rel=0.1)  # measured 1.03
    np.testing.assert_allclose(p["soot"] * OVERLAP, e.soot * fuel("hydrocarbon").soot(p["temperature"]), rtol=1e-5)
