"""Lightning generation (skyfire.phenomena.lightning): the tree, the strike over time, the
point lights for the cloud. NumPy only, no renderer."""
import ast
from pathlib import Path

import numpy as np
import pytest

from skyfire.phenomena import Lightning
from skyfire.phenomena.data import Segments
from skyfire.phenomena.lightning import LUMINANCE

from .tolerances import SEGMENT_POWER_RTOL, SHUTTER_MIDPOINT_SAMPLES

PAPER_SEGMENTS = 287  # the paper's lightning row (section 4)
KINDS = [dict(), dict(target_kind="cloud", start=(-1.0, 1.2, 0.0), target=(1.0, 1.0, 0.3)),
         dict(target_kind="air", target=(0.6, 0.3, -0.2))]


def strike_times(bolt, n=1201):
    """(n,) seconds from before the leader to after the last flash has faded."""
    return np.linspace(bolt.start_time - 0.05, bolt.stroke_times()[-1] + bolt.fade_time + 0.05, n)


def total_power(bolt, t):
    """W: the bolt's emitted power at time t, sum of 4 pi I L over segments and colours."""
    s = bolt.segments(t)
    return 4 * np.pi * float(np.sum(s.emission.astype(np.float64) * np.linalg.norm(s.end - s.start, axis=1)[:, None]))


# -- the tree -----------------------------------------------------------------------------
@pytest.mark.parametrize("kw", KINDS, ids=["ground", "cloud", "air"])
def test_tree_is_connected_and_parents_come_first(kw):
    bolt = Lightning(seed=3, **kw)
    s = bolt.segments(bolt.connect_time)
    assert isinstance(s, Segments)
    n = len(s.start)
    child = np.arange(1, n)
    assert s.parent[0] == -1 and np.all(s.parent[1:] >= 0) and np.all(s.parent[1:] < child)
    # each segment starts exactly where its parent ends (bit for bit, in the float32 data)
    assert np.array_equal(s.start[child], s.end[s.parent[child]])
    assert np.array_equal(s.start[0], bolt.start.astype(np.float32))
    # a segment continues its parent's channel or starts a branch one generation on
    step = s.generation[child] - s.generation[s.parent[child]]
    assert set(np.unique(step)) == {0, 1}
    main = np.flatnonzero(s.generation == 0)
    assert np.array_equal(main, np.arange(len(main)))  # the main channel first, in order
    assert np.all(np.linalg.norm(s.end - s.start, axis=1) > 0)


def test_branches_are_thinner_and_dimmer_than_their_parents():
    bolt = Lightning()
    s = bolt.segments(bolt.connect_time)
    fork = np.flatnonzero(s.generation[1:] > s.generation[s.parent[1:]]) + 1
    assert s.generation.max() >= 2 and len(fork) >= 10  # branches of branches: not vacuous
    parent = s.parent[fork]
    assert np.all(s.radius[fork] < s.radius[parent])
    assert np.all(s.emission[fork] < s.emission[parent])
    # along a channel the radius and intensity stay those of its generation
    same = np.flatnonzero(s.generation[1:] == s.generation[s.parent[1:]]) + 1
    assert np.array_equal(s.radius[same], s.radius[s.parent[same]])
    assert np.array_equal(s.emission[same], s.emission[s.parent[same]])


def test_seed_reproduces_the_bolt_exactly_and_other_seeds_differ():
    def data(seed):
        bolt = Lightning(seed=seed)
        s = bolt.segments(0.3)
        return [s.start, s.end, s.radius, s.emission, s.parent, s.generation, s.bbox_min, s.bbox_max,
                *bolt.point_lights(0.3, 6), bolt.stroke_times()]
    a, b, c = data(9), data(9), data(10)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert a[0].shape != c[0].shape or np.abs(a[0] - c[0]).max() > 0.05
    assert not np.array_equal(a[-1], c[-1])  # the re-strokes' spacing is seeded too


@pytest.mark.parametrize("seed", range(6))
def test_main_channel_reaches_the_target_and_stays_above_ground(seed):
    for kw in (dict(), KINDS[1]):
        bolt = Lightning(seed=seed, **kw)
        s = bolt.segments(0.0)
        last = np.flatnonzero(s.generation == 0)[-1]
        assert np.linalg.norm(s.end[last] - bolt.target) < bolt.segment_length
    # nearly level: displacements across the chord point up and down, so both the main
    # channel and its branches would dip below the ground without the clamp
    bolt = Lightning(seed=seed, start=(0.0, 0.3, 0.0), target=(2.0, 0.0, 0.0), generations=1)
    s = bolt.segments(0.0)
    for gen in (s.generation == 0, s.generation > 0):
        assert s.end[gen][:, 1].min() >= np.float32(bolt.target[1])
    assert np.sum(s.end[:, 1] == np.float32(bolt.target[1])) > 1  # it does touch (not only at the end)


def test_open_air_ends_near_but_not_on_its_target():
    bolt = Lightning(target_kind="air", target=(0.6, 0.3, 0.0))
    s = bolt.segments(0.0)
    end = s.end[np.flatnonzero(s.generation == 0)[-1]]
    chord = np.linalg.norm(bolt.target - bolt.start)
    assert 0 < np.linalg.norm(end - bolt.target) < 4 * bolt.jaggedness * chord


def test_segment_count_near_the_papers_at_defaults():
    counts = np.array([len(Lightning(seed=seed).segments(0.0).start) for seed in range(20)])
    assert abs(len(Lightning().segments(0.0).start) - PAPER_SEGMENTS) <= 0.05 * PAPER_SEGMENTS
    assert abs(counts.mean() - PAPER_SEGMENTS) <= 0.1 * PAPER_SEGMENTS
    seg = Lightning().segments(0.0)
    lengths = np.linalg.norm(seg.end - seg.start, axis=1)
    assert abs(np.median(lengths) / Lightning().segment_length - 1) < 0.25  # segment_length means it


def test_main_channel_is_jagged_alike_at_every_scale():
    # self-similar: the mean turning angle between successive chords of k segments hardly
    # changes with k (Hill 1968); a random walk or a smoothed path would not keep it
    angles = {k: [] for k in (1, 4, 16)}
    for seed in range(8):
        s = Lightning(seed=seed, segment_length=0.004, generations=0).segments(0.0)
        main = s.generation == 0
        pts = np.vstack([s.start[main], s.end[main][-1:]]).astype(np.float64)
        for k in angles:
            d = np.diff(pts[::k], axis=0)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            angles[k] += list(np.degrees(np.arccos(np.clip(np.sum(d[1:] * d[:-1], 1), -1, 1))))
    mean = {k: np.mean(v) for k, v in angles.items()}
    assert all(15 < m < 40 for m in mean.values()), mean
    assert max(mean.values()) < 1.35 * min(mean.values()), mean
    straight = Lightning(jaggedness=0.0, generations=0).segments(0.0)
    d = straight.end - straight.start
    assert np.allclose(np.cross(d, Lightning().target - Lightning().start), 0, atol=1e-6)


def test_box_holds_every_capsule_and_the_margin_and_never_changes():
    bolt = Lightning(margin=0.07)
    boxes = [bolt.segments(t) for t in (-1.0, 0.1, bolt.connect_time, 5.0)]
    s = boxes[0]
    pad = (s.radius + 0.07)[:, None]
    assert np.allclose(s.bbox_min, (np.minimum(s.start, s.end) - pad).min(axis=0), atol=1e-6)
    assert np.allclose(s.bbox_max, (np.maximum(s.start, s.end) + pad).max(axis=0), atol=1e-6)
    for b in boxes[1:]:
        assert np.array_equal(b.bbox_min, s.bbox_min) and np.array_equal(b.bbox_max, s.bbox_max)
        assert np.array_equal(b.start, s.start)


# -- the strike over time -----------------------------------------------------------------
def test_leader_grows_monotonically_from_the_start_and_dimly():
    bolt = Lightning(start_time=0.1)
    peak = bolt.segments(bolt.connect_time).emission
    before = None
    for t in np.linspace(0.0, bolt.connect_time, 200, endpoint=False):
        s = bolt.segments(t)
        lit = s.emission.max(axis=1) > 0
        if t < bolt.start_time:
            assert not lit.any()
        if before is not None:
            assert np.all(lit[before])  # nothing grown goes dark while the leader grows
        # grown from the start: a lit segment's parent is lit
        assert np.all(lit[s.parent[lit & (s.parent >= 0)]])
        assert np.allclose(s.emission[lit], bolt.leader_brightness * peak[lit], rtol=1e-6)
        before = lit
    assert before.sum() > 0.9 * len(before)  # just before the stroke nearly all of it is grown
    grown = [int((bolt.segments(t).emission.max(axis=1) > 0).sum()) for t in np.linspace(0.1, 0.15, 6)]
    assert grown == sorted(grown) and grown[-1] > grown[0]


def test_return_stroke_is_the_brightest_moment_and_restrokes_flicker_then_dark():
    bolt = Lightning(seed=4)
    times = strike_times(bolt)
    power = np.array([total_power(bolt, t) for t in times])
    strokes = bolt.stroke_times()
    assert len(strokes) == 1 + bolt.restrokes
    peak = np.argmax(power)
    assert times[peak] == times[times >= bolt.connect_time][0]
    assert total_power(bolt, bolt.connect_time) >= power.max()
    for prev, t in zip(strokes[:-1], strokes[1:]):
        flash = total_power(bolt, t)
        assert flash < power[peak]
        assert np.all(bolt.segments(t).emission[0] < bolt.segments(bolt.connect_time).emission[0])
        # each re-stroke is a new flash: brighter than just before it and than the dip before
        between = power[(times > prev) & (times < t)]
        assert flash > 1.5 * total_power(bolt, t - 1e-6) and flash > 1.5 * between.min()
        # only the main channel flashes again (dart leaders retrace it)
        s = bolt.segments(t)
        assert np.all(s.emission[s.generation > 0] == 0) and np.all(s.emission[s.generation == 0] > 0)
    dark = times > strokes[-1] + bolt.fade_time
    assert np.all(power[dark] == 0) and np.all(power[times < bolt.start_time] == 0)
    assert total_power(bolt, strokes[-1] + 0.5 * bolt.fade_time) > 0  # the last one fades slowly


@pytest.mark.parametrize("window", [(0.05, 0.1), (0.2, 0.03), (0.28, 0.11), (0.0, 0.8)],
                         ids=["leader", "stroke", "restrokes", "whole"])
def test_shutter_averages_the_instantaneous_light(window):
    # the closed form against the mean of instantaneous samples (midpoint rule): each step
    # of the glow (a segment grown, a flash begun) errs by at most its height / samples
    bolt = Lightning(seed=4)
    t0, shutter = window
    n = SHUTTER_MIDPOINT_SAMPLES
    samples = np.mean([bolt.brightness(t) for t in t0 + (np.arange(n) + 0.5) * shutter / n], axis=0)
    assert np.allclose(bolt.brightness(t0, shutter), samples, rtol=0, atol=3.0 / n)
    assert bolt.brightness(t0, shutter).max() > 10.0 / n  # not all dark


def test_frames_with_a_full_shutter_hold_all_the_strikes_light():
    # frames at k / 24 exposed 1 / 24 s each: their light sums to the strike's, whatever
    # the phase of the flashes against the frames
    bolt = Lightning(seed=4, start_time=0.013)
    times, a, fade = bolt.stroke_times(), bolt.restroke_brightness, bolt.fade_time
    durations = [bolt.return_stroke_time] * bolt.restrokes + [fade]
    amplitudes = [1.0] + [a] * bolt.restrokes
    s0 = bolt.segments(0.0)
    main = s0.generation == 0
    grow = bolt.start_time + bolt.tree()["arrival"] / bolt.leader_speed
    expected = bolt.leader_brightness * (bolt.connect_time - grow)  # seconds at the leader's glow
    expected += np.where(main, sum(x * d / 4 for x, d in zip(amplitudes, durations)), durations[0] / 4)
    frames = np.arange(-2, int((times[-1] + fade) * 24) + 3) / 24
    light = sum(bolt.brightness(t, 1 / 24) for t in frames) / 24
    assert np.allclose(light, expected, rtol=1e-9, atol=0)
    # the frame that holds the return stroke flashes: much brighter than the one before
    k = int(np.searchsorted(frames, bolt.connect_time, side="right")) - 1
    assert bolt.brightness(frames[k], 1 / 24)[0] > 3 * bolt.brightness(frames[k - 1], 1 / 24)[0]


def test_a_frame_is_a_pure_function_of_time():
    a, b = Lightning(seed=5), Lightning(seed=5)
    for t in (0.9, 0.05, 0.3):  # a's frames out of order, b's fresh
        a.segments(t)
    for t in (0.05, 0.3, 0.9):
        assert np.array_equal(a.segments(t).emission, Lightning(seed=5).segments(t).emission)
        assert np.array_equal(a.point_lights(t, 5)[1], b.point_lights(t, 5)[1])


def test_intensity_is_the_main_channels_luminance_and_colour_only_tints():
    bolt = Lightning(intensity=3.0, colour=(2.0, 2.0, 4.0))
    main = bolt.segments(bolt.connect_time).emission[0].astype(np.float64)
    assert main @ LUMINANCE == pytest.approx(3.0, rel=1e-6)
    assert main[2] == pytest.approx(2 * main[0], rel=1e-6)
    r, g, b = Lightning().colour
    assert b > g > r > 0.4 * b  # the default: white with a blue-violet tint


# -- point lights ---------------------------------------------------------------------------
def test_point_lights_conserve_the_channels_power_and_flash_with_it():
    bolt = Lightning(seed=6)
    strokes = bolt.stroke_times()
    for t, shutter in ((0.5 * bolt.connect_time, 0), (bolt.connect_time, 0), (strokes[1] + 0.005, 0),
                       (strokes[-1] + 0.1, 0), (bolt.connect_time - 0.01, 1 / 48)):
        s = bolt.segments(t, shutter)
        line = np.sum(s.emission.astype(np.float64) * np.linalg.norm(s.end - s.start, axis=1)[:, None], axis=0)
        for count in (1, 7, 24):
            pos, intensity = bolt.point_lights(t, count, shutter)
            assert pos.shape == (count, 3) and intensity.shape == (count, 3)
            assert pos.dtype == np.float64 and intensity.dtype == np.float64
            # 4 pi J summed over the lights = 4 pi I L summed over the segments, per colour
            assert np.allclose(4 * np.pi * intensity.sum(axis=0), 4 * np.pi * line, rtol=SEGMENT_POWER_RTOL, atol=0)
            assert np.all(line > 0) and np.all(intensity >= 0)
            assert np.all(pos >= s.bbox_min) and np.all(pos <= s.bbox_max)
    for t in (bolt.start_time - 0.01, strokes[-1] + bolt.fade_time + 0.01):
        pos, intensity = bolt.point_lights(t, 7)
        assert np.all(intensity == 0) and np.all(np.isfinite(pos))


def test_point_lights_spread_along_the_channel():
    bolt = Lightning(seed=6)
    s = bolt.segments(bolt.connect_time)
    pos, intensity = bolt.point_lights(bolt.connect_time, 8)
    mid = 0.5 * (s.start + s.end).astype(np.float64)
    # every light sits close to the channel, and they cover its height (not one blob)
    gap = np.min(np.linalg.norm(pos[:, None] - mid[None], axis=2), axis=1)
    assert np.all(gap < 0.1)
    assert np.ptp(pos[:, 1]) > 0.6 * np.ptp(mid[:, 1])
    assert np.all(intensity.sum(axis=1) > 0)
    # more lights than segments: one per segment
    few = Lightning(generations=0, segment_length=0.2)
    n = len(few.segments(0.0).start)
    assert len(few.point_lights(few.connect_time, n + 5)[0]) == n


# -- parameters ---------------------------------------------------------------------------
@pytest.mark.parametrize("key, value", [
    ("start", (0, 1)), ("target", (0, np.nan, 0)), ("target", (0.0, 1.0, 0.0)), ("target_kind", "sea"),
    ("start", (0.0, -1.0, 0.0)), ("seed", -1), ("seed", 1.5), ("segment_length", 0.0),
    ("segment_length", 1e-9), ("jaggedness", 0.6), ("branch_probability", 1.5), ("branch_angle", -5),
    ("branch_length", 2.0), ("generations", -1), ("radius", 0.0), ("radius_ratio", 0.0),
    ("intensity", -1.0), ("intensity_ratio", 1.2), ("colour", (0, 0, 0)), ("colour", (1, -1, 1)),
    ("leader_speed", 0.0), ("leader_brightness", 2.0), ("start_time", np.inf), ("return_stroke_time", 0),
    ("restrokes", 2.5), ("restroke_interval", -0.1), ("restroke_jitter", 1.0), ("restroke_brightness", 1.5),
    ("fade_time", 0.0), ("margin", -0.1), ("radius", "thick"), ("generations", True), ("shutter", -0.01)])
def test_bad_parameters_are_refused_naming_the_key(key, value):
    with pytest.raises(ValueError, match=f"lightning '{key}'"):
        if key == "shutter":  # the camera's, passed per frame
            Lightning().segments(0.2, shutter=value)
        else:
            Lightning(**{key: value})


def test_bad_point_light_count_is_refused():
    with pytest.raises(ValueError, match="'count'"):
        Lightning().point_lights(0.3, 0)


def test_keys_are_the_fields():
    keys = Lightning.keys()
    assert keys[:3] == ("start", "target", "target_kind") and "lights_cloud" not in keys
    assert all(hasattr(Lightning(), k) for k in keys)


def test_generator_imports_nothing_from_the_renderer():
    source = Path(__file__).parents[1] / "phenomena" / "lightning.py"
    names = set()
    for node in ast.walk(ast.parse(source.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add("." * node.level + (node.module or ""))
    assert names <= {"__future__", "collections", "dataclasses", "numpy", ".data"}, names
