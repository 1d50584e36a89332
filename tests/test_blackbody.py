"""The black body colour table (skyfire.render.blackbody) against colour-science and
Planck's closed forms."""
import ast
import warnings
from pathlib import Path

import colour
import numpy as np
import pytest

from skyfire.render.blackbody import (COLOUR_SPACES, MODES, T_MAX, T_MIN, blackbody_table, blackbody_xyz,
                                      planck)

from .tolerances import BLACKBODY_INTERPOLATION_RTOL, FLOAT32_ROUNDING_RTOL

CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
D65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
ROWS = [0, 1, 170, 341, 512, 700, 1023, 1500, 2047]  # 500 K, ~1000 K, ~1500 K, ... 6500 K


def reference_rgb(temperature, colour_space):
    """colour-science's own chain: sd_blackbody -> sd_to_XYZ (absolute: k = 1, summed at
    the observer's 1 nm) -> XYZ_to_RGB with no chromatic adaptation, clipped at 0."""
    sd = colour.sd_blackbody(temperature, CMFS.shape)
    xyz = colour.sd_to_XYZ(sd, CMFS, k=1, method="Integration")
    rgb = colour.XYZ_to_RGB(xyz, COLOUR_SPACES[colour_space], chromatic_adaptation_transform=None)
    return np.maximum(rgb, 0.0)


@pytest.mark.parametrize("colour_space", sorted(COLOUR_SPACES))
def test_table_rows_match_colour_science(colour_space):
    physical = blackbody_table("physical", colour_space)
    chroma = blackbody_table("chromaticity", colour_space)
    weights = colour.RGB_COLOURSPACES[COLOUR_SPACES[colour_space]].matrix_RGB_to_XYZ[1]
    for row in ROWS:
        t = physical.temperatures[row]
        ref = reference_rgb(t, colour_space)
        np.testing.assert_allclose(physical.values[row], ref, rtol=FLOAT32_ROUNDING_RTOL, atol=0,
                                   err_msg=f"{t} K")
        np.testing.assert_allclose(chroma.values[row], ref / (ref @ weights), rtol=FLOAT32_ROUNDING_RTOL,
                                   atol=0, err_msg=f"{t} K")


def test_planck_integrates_to_stefan_boltzmann():
    # the integral of B over all wavelengths is sigma T^4 / pi; the CIE's c2 (ITS-90,
    # 1.4388e-2 m K) differs from hc/k (1.438777e-2) by 1.6e-5, so sigma by 6.4e-5
    sigma = 5.670374419e-8
    wl = np.linspace(50.0, 2e6, 4_000_001)  # nm; midpoint sum, the tails hold < 1e-6
    for t in (800.0, 2000.0, 6500.0):
        total = planck(0.5 * (wl[1:] + wl[:-1]), t).sum() * (wl[1] - wl[0])
        assert total == pytest.approx(sigma * t ** 4 / np.pi, rel=2e-4)


def test_physical_rows_grow_steeply_and_chromaticity_rows_have_luminance_one():
    tab = blackbody_table("physical")
    y = blackbody_xyz(tab.temperatures)[:, 1]
    assert np.all(np.diff(y) > 0)
    # in the visible, far faster than T^4: Wien's exp(-c2 / (lambda T))
    assert y[np.searchsorted(tab.temperatures, 2000.0)] / y[np.searchsorted(tab.temperatures, 1000.0)] > 1e5
    chroma = blackbody_table("chromaticity")
    weights = colour.RGB_COLOURSPACES[COLOUR_SPACES["rec709"]].matrix_RGB_to_XYZ[1]
    np.testing.assert_allclose(chroma.values @ weights, 1.0, rtol=1e-6)
    assert chroma.values.min() >= 0 and tab.values.min() >= 0


@pytest.mark.parametrize("mode", sorted(MODES))
def test_interpolated_table_follows_planck_between_rows(mode):
    tab = blackbody_table(mode)
    t = tab.temperatures
    mid = 0.5 * (t[1:] + t[:-1])
    mid = mid[mid >= 1000.0]
    fine = blackbody_table(mode, n=2 * len(t) - 1)  # its odd rows are the midpoints
    exact = fine.values[2 * np.searchsorted(t, mid) - 1].astype(np.float64)
    np.testing.assert_allclose(fine.temperatures[2 * np.searchsorted(t, mid) - 1], mid)
    err = np.abs(tab.sample(mid) - exact).max(axis=1) / np.abs(exact).max(axis=1)
    assert err.max() < BLACKBODY_INTERPOLATION_RTOL
    # the lookup is clamped to the end rows outside the range
    np.testing.assert_array_equal(tab.sample([T_MIN - 100.0, T_MAX + 100.0]), tab.values[[0, -1]])
    np.testing.assert_allclose(tab.sample(t[[3, 700]]), tab.values[[3, 700]], rtol=1e-12)


@pytest.mark.parametrize("colour_space", sorted(COLOUR_SPACES))
def test_colour_moves_from_red_through_orange_and_yellow_to_white(colour_space):
    tab = blackbody_table("chromaticity", colour_space)
    rows, t = tab.values[::32].astype(np.float64), tab.temperatures[::32]
    # green and blue catch up with red as T rises (from 0 where the gamut clips them)
    g, b = rows[:, 1] / rows[:, 0], rows[:, 2] / rows[:, 0]
    assert np.all(np.diff(g) >= 0) and np.all(np.diff(b[t > 1000.0]) >= 0)
    assert np.all(np.diff(g[t > 1000.0]) > 0) and np.all(np.diff(b[t > 2000.0]) > 0) and b[-1] > 0.9
    xyz = rows @ colour.RGB_COLOURSPACES[COLOUR_SPACES[colour_space]].matrix_RGB_to_XYZ.T
    xy = xyz[:, :2] / xyz.sum(axis=1, keepdims=True)
    wavelength = np.array([colour.dominant_wavelength(p, D65)[0] for p in xy])
    purity = np.array([colour.excitation_purity(p, D65) for p in xy])
    # hue: the dominant wavelength falls from deep red through orange into yellow until
    # the colour is nearly white (there the dominant wavelength is ill-defined)
    below = t <= 4500.0
    assert np.all(np.diff(wavelength[below]) <= 0)
    assert wavelength[0] >= 610 and wavelength[below][-1] < 585
    assert np.any((wavelength > 590) & (wavelength < 605)) and np.any((wavelength > 575) & (wavelength < 590))
    # saturation: falls toward the white point, which the Planckian locus passes closest
    # near 6300 K (the red end's rows clipped to the gamut stay put)
    assert np.all(np.diff(purity[(t > 1000.0) & (t < 6000.0)]) < 0)
    assert purity[0] > 0.9 and purity.min() < 0.02 and purity[-1] < 0.05


def test_tables_are_cached_read_only_and_build_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tab = blackbody_table("physical", "acescg", 600.0, 4000.0, 257)
    assert blackbody_table("physical", "acescg", 600.0, 4000.0, 257) is tab
    assert tab.values.dtype == np.float32 and tab.values.shape == (257, 3)
    with pytest.raises(ValueError):
        tab.values[0, 0] = 1.0


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="'mode' must be one of"):
        blackbody_table("nope")
    with pytest.raises(ValueError, match="'colour_space' must be one of"):
        blackbody_table("physical", "srgb-ish")
    with pytest.raises(ValueError, match="t_min < t_max"):
        blackbody_table("physical", "rec709", 2000.0, 1000.0)
    with pytest.raises(ValueError, match="n >= 2"):
        blackbody_table("physical", "rec709", 500.0, 1000.0, 1)
    with pytest.raises(ValueError, match="temperature"):
        blackbody_xyz([1000.0, 0.0])


def test_render_side_imports_nothing_from_phenomena():
    source = Path(__file__).parents[1] / "render" / "blackbody.py"
    names = [n.module or "" for n in ast.walk(ast.parse(source.read_text())) if isinstance(n, ast.ImportFrom)]
    names += [a.name for n in ast.walk(ast.parse(source.read_text())) if isinstance(n, ast.Import) for a in n.names]
    assert not any("phenomena" in name for name in names)
