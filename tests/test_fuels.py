"""Fuels (skyfire.phenomena.fuels): the registry, ignition, the sampled tables, CSV files."""
import numpy as np
import pytest

from skyfire.phenomena.fuels import CSV_COLUMNS, FUELS, Fuel, fuel, read_fuel_csv
from skyfire.render.blackbody import T_MAX, T_MIN, blackbody_table

BUILT_IN = sorted(set(FUELS) - {"custom"})


@pytest.mark.parametrize("name", BUILT_IN)
def test_nothing_glows_below_ignition(name):
    f = fuel(name)
    rng = np.random.default_rng(0)
    cold = rng.uniform(T_MIN, f.ignition, 2000)
    assert np.all(f.colour(cold) == 0.0)
    assert np.all(f.colour(f.ignition + 300.0) > 0.0)
    # the sampled table, read with a kernel's linear interpolation, is 0 below ignition
    # too, though ignition falls between rows; it glows within one row above ignition
    table = f.sampled(T_MIN, T_MAX, 2048)
    rows = np.linspace(T_MIN, T_MAX, 2048)
    step = rows[1] - rows[0]
    assert (f.ignition - T_MIN) / step % 1.0 > 0.05  # between rows
    for c in range(3):
        assert np.all(np.interp(cold, rows, table.multiplier[:, c]) == 0.0)
    first = rows[np.argmax(table.multiplier.max(axis=1) > 0)]
    assert f.ignition < first <= f.ignition + 2 * step
    assert table.multiplier.dtype == np.float32 and table.soot_yield.shape == (2048,)
    np.testing.assert_allclose(table.soot_yield, f.soot(rows), rtol=1e-6)


def test_hydrocarbon_is_sooty_and_glows_as_a_black_body():
    f = fuel("hydrocarbon")
    t = np.linspace(1000.0, 3000.0, 201)
    np.testing.assert_array_equal(f.colour(t), 1.0)
    # soot appears as the gas cools: the yield rises as temperature falls, to 1
    y = f.soot(np.linspace(3000.0, 500.0, 251))
    assert np.all(np.diff(y) >= 0) and y[0] < 0.2 and y[-1] == 1.0


def test_methane_is_clean_with_a_blue_base():
    f = fuel("methane")
    assert f.soot(np.linspace(500.0, 3000.0, 100)).max() <= 0.05
    chroma = blackbody_table("chromaticity")
    for t in (2150.0, 2250.0, 2400.0):
        r, g, b = f.colour(t) * chroma.sample(t)
        assert b > g > r, t  # blue, where a black body is orange
    r, g, b = f.colour(1500.0) * chroma.sample(1500.0)
    assert r > g > b  # the cooler gas: a faint orange
    assert (f.colour(1500.0) * chroma.sample(1500.0)).sum() < chroma.sample(1500.0).sum()


def test_custom_fuel_reads_a_csv(tmp_path):
    path = tmp_path / "fuel.csv"
    path.write_text("# a test fuel\n" + ",".join(CSV_COLUMNS) + "\n\n900, 0.3, 0.3, 0.3, 1\n1200,0.5,0.6,0.7,0.5\n"
                    "2000, 1, 1, 2, 0.25\n")
    f = fuel("custom", path)
    assert isinstance(f, Fuel) and f.ignition == 900.0
    np.testing.assert_array_equal(f.temperature, [900.0, 1200.0, 2000.0])
    np.testing.assert_allclose(f.colour([1100.0, 1600.0, 5000.0]),
                               [[1.3 / 3, 0.5, 1.7 / 3], [0.75, 0.8, 1.35], [1.0, 1.0, 2.0]])
    assert f.soot(1600.0) == pytest.approx(0.375)
    # the first row is the ignition: a step from nothing to its multiplier
    assert np.all(f.colour([100.0, 899.0]) == 0.0) and np.all(f.colour(900.0) == 0.3)
    assert read_fuel_csv(path).name == str(path)


@pytest.mark.parametrize("text, message", [
    ("900,0,0,0,1\n1000,1,1\n", "line 2: expected 5 columns"),
    ("900,0,0,0,1\n1000,1,one,1,1\n", "line 2: g 'one' is not a number"),
    ("900,0,0,0,1\n1000,1,1,1,nan\n", "line 2: soot_yield 'nan' is not finite"),
    ("# header\n1000,0,0,0,1\n900,1,1,1,1\n", "line 3: temperatures must increase, 900 follows 1000"),
    ("1000,0,0,0,1\n1000,1,1,1,1\n", "line 2: temperatures must increase"),
    ("900,0,0,0,1\n1000,1,-1,1,1\n", "line 2: colour multiplier r, g, b must be >= 0"),
    ("900,0,0,0,1.5\n1000,1,1,1,1\n", "line 1: soot_yield must be in"),
    ("-5,0,0,0,1\n1000,1,1,1,1\n", "line 1: temperature must be > 0 K"),
    ("temperature,r,g,b,soot_yield\n900,0,0,0,1\n", "needs at least 2 rows"),
    ("temperature,red,g,b,soot_yield\n900,0,0,0,1\n", "line 1: temperature 'temperature' is not a number"),
])
def test_bad_csv_is_named_by_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=f"fuel file {path}.*"):
        read_fuel_csv(path)
    with pytest.raises(ValueError) as info:
        read_fuel_csv(path)
    assert message in str(info.value)


def test_missing_or_unreadable_csv(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_fuel_csv(tmp_path / "none.csv")
    path = tmp_path / "binary.csv"
    path.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ValueError, match=f"fuel file {path}: cannot read it"):
        read_fuel_csv(path)


def test_registry_errors():
    with pytest.raises(ValueError, match="'fuel' must be one of"):
        fuel("wood")
    with pytest.raises(ValueError, match="'fuel_file' is given exactly when fuel = 'custom'"):
        fuel("custom")
    with pytest.raises(ValueError, match="'fuel_file' is given exactly when"):
        fuel("methane", "x.csv")
    with pytest.raises(ValueError, match="strictly increasing"):
        Fuel("x", [1000.0, 900.0], np.ones((2, 3)), [0.0, 0.0], 900.0)
    with pytest.raises(ValueError, match="soot yields must be in"):
        Fuel("x", [900.0, 1000.0], np.ones((2, 3)), [0.0, 2.0], 900.0)
    with pytest.raises(ValueError, match="t_min < t_max"):
        fuel().sampled(1000.0, 900.0, 10)
