"""Lightning as a tree of line segments (the paper's section 3.2 and figure 7) and a strike
that flashes over time. NumPy only; hands :class:`skyfire.phenomena.data.Segments` to the
renderer, which draws each segment as a capsule of emission (the paper's cylinder
textures), added along the view (eq. 12).

Shape: random midpoint displacement, self-similar, with stochastic branching
---------------------------------------------------------------------------
The main channel runs from ``start`` to ``target`` as a polyline built by random midpoint
displacement (Fournier, Fussell and Carpenter 1982, "Computer rendering of stochastic
models"): the straight chord is cut in two, the cut point is moved perpendicular to the
chord by a Gaussian of standard deviation ``jaggedness`` times the chord's length (per
perpendicular axis), and both halves are cut again, down to ``segment_length``. The
displacement is the same fraction of the chord at every scale, so the path is
statistically self-similar: kinks of every size, from the wiggles of the whole channel to
a leader's steps, and the same turning angles at every scale, as Hill (1968, "Analysis of
irregular paths of lightning channels", J. Geophys. Res. 73) measured on photographs of
lightning: a mean change of direction of about 16 degrees whatever the segment length
(5 to 70 m). The default jaggedness, 0.09, gives 17-23 degrees between successive chords
of 1 to 16 segments seen in projection (25-30 in 3D), and a channel about 1.25 times as
long as its chord. Branches fork at vertices of their parent (p (m - 1) of a channel's m - 1
inner vertices for ``branch_probability`` p, rounded at random, drawn uniformly), at an
angle about ``branch_angle`` to the parent's way ahead (the chord from the fork to the
parent's end: a downward leader's branches point downward too), aimed a fraction
``branch_length`` of that chord's length away, and are built by the same displacement, as
are their own branches, up to ``generations``: a branch is a smaller copy of the process.

Why not the dielectric breakdown model (Niemeyer, Pietronero and Wiesmann 1984; Kim and
Lin 2007, "Fast animation of lightning using an adaptive mesh"): it solves a Laplace
equation for the electric potential after every step of growth, seconds per bolt even on
their adaptive mesh, and its shape is steered only indirectly (through boundary charges
and the exponent eta): it is hard to make it land on a given point with a given number of
segments. Midpoint displacement costs O(segments), lands exactly on the target, and each
look parameter means one thing. Why not a walk of segments turning by random angles (Reed
and Wyvill 1994, "Visual simulation of lightning", after Hill's statistics): it matches the
turning angles at the step's scale only (beyond a few steps it wanders as a random walk, or
is straight where it is pulled toward a target), and it lands on a target only if steered.

A branch's segments that would be grown later than the moment the main channel reaches
the target (further from the start along the tree than the main channel's length) are cut
off: the leader stops growing when it connects, so they would never be seen. For a
``ground`` target nothing goes below the ground plane (y = target's y; y is up).

Targets (``target_kind``): "ground" and "cloud" end the main channel exactly at
``target`` (a ground point; another cloud's base or inside); "air" (a discharge that ends
in open air) aims at ``target`` but ends displaced from it by a displacement like a
midpoint's, petering out.

Light: ``intensity`` (W/(sr m)) is the radiant intensity per unit length of the main
channel at the return stroke's peak, its luminance: the emission is intensity * colour
with ``colour`` scaled to Rec. 709 luminance 1 (colour sets the hue only). A line of
length L and intensity per length I emits 4 pi I L watts. Units are the renderer's scene
units, where configs/cumulus.toml's sun has irradiance 9: a long straight channel gives
irradiance 2 I / d at distance d, so the default 1 W/(sr m) gives 4 half a world unit away.
(A real return stroke radiates a peak optical power of order 1e10 W, Krider, Dawson and
Uman 1968, over a few km of channel: of order 1e5 W/(sr m).) Each generation of branches has
``intensity_ratio`` times its parent's intensity and ``radius_ratio`` times its radius.

Default colour: a return stroke's channel is a ~28,000 K plasma (Orville 1968: 20,000 -
30,000 K peak temperature from its N II line ratios) whose visible light is a continuum
plus lines of singly ionised nitrogen (N II 399.5, 463.0, 500.5, 567.9, 594.2 nm) and
H-alpha (656.3 nm; its O I 777.4 and 844.6 nm lines are near infrared, unseen). Half the
visible power in a 28,000 K Planck continuum and half in those lines (N II 500.5 the
strongest, weights 0.6, 0.8, 1, 0.5, 0.3 and H-alpha 0.6), through the CIE 1931 2-degree
observer into linear Rec. 709 and scaled to luminance 1, gives DEFAULT_COLOUR: blue-white
(the Planck continuum alone gives 0.72, 0.99, 1.96; the lines alone 0.75, 1.04, 1.35),
with red above a pure sky-blue's from H-alpha and the violet N II line: the violet-blue
tint around a white, saturated core.

Strike over time (t in seconds; a frame is a pure function of the parameters and t)
-----------------------------------------------------------------------------------
- Stepped leader, from ``start_time``: the tree grows from the start at ``leader_speed``
  world units of channel per second, along every branch at once; a segment appears
  whole when the front has passed its end (the leader grows in steps), glowing at
  ``leader_brightness`` of its return-stroke intensity (a stepped leader is fainter than
  a dart leader, whose peak light is ~0.1 of its return stroke's: Idone and Orville 1985).
- Return stroke, when the front reaches the end of the main channel (t_c = start_time +
  main channel length / leader_speed): every segment flashes at full intensity, decaying
  as (1 - u / return_stroke_time)^3 (u the time since the stroke, 0 from u =
  return_stroke_time on): a return stroke peaks within microseconds, then the hot
  channel cools.
- Re-strokes (``restrokes``, spaced ``restroke_interval`` seconds, each spacing scaled by
  a seeded factor in [1 - restroke_jitter, 1 + restroke_jitter]): subsequent strokes
  follow the main channel only (as dart leaders retrace it; branches stay dark), at
  ``restroke_brightness`` of the first, the same pulse; overlapping flashes add. Between
  flashes shorter than their spacing the channel goes dark: it flickers.
- The last stroke fades over ``fade_time`` instead, then the bolt is dark.
Real timings: a stepped leader moves ~2e5 m/s (a 3 km channel in 15 ms, under a frame at 24
fps), strokes come 3-5 per flash about 60 ms apart, a subsequent stroke's peak current
about half the first's (Rakov and Uman 2003, "Lightning: physics and effects"). The default
timing is real but for the leader, slowed to 6 world units per second so its growth
spans a few frames; set leader_speed = 2e5 / (metres per world unit) for real time.

Flashes are shorter than a frame (40 ms against 42 ms at 24 fps): sampled at instants, a
frame would catch each at a random phase or miss it. ``shutter`` (a keyword of
:meth:`Lightning.segments` and :meth:`Lightning.point_lights`, the camera's exposure in
seconds) averages the light over [t, t + shutter] in closed form instead, as film does:
with frames at k / fps and shutter = 1 / fps, the frames together hold exactly the light
of the whole strike. A frame then shows a flash's energy, not its peak: the slowly fading
last stroke can make a brighter frame than the brief first one, as in video of lightning.

The tree is built once per Lightning (on first use); segments(t) only changes
brightness, so the renderer's layout stays the same for every frame of a strike.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from .data import Segments, vec3

TARGET_KINDS = ("ground", "cloud", "air")
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 / sRGB primaries, linear
# 28,000 K continuum + N II / H-alpha lines, luminance 1 (module doc)
DEFAULT_COLOUR = (0.735, 1.016, 1.617)
MAX_MAIN_SEGMENTS = 100_000  # guards against a segment_length far below the bolt's size
KMEANS_ITERATIONS = 100


@dataclass(frozen=True, eq=False)
class Lightning:
    """One lightning flash; the field names are the keys of a ``[[volumes]] type =
    "lightning"`` table. World units for lengths, seconds for times (module doc).

    start : (3,) world point the bolt leaves from (a cloud's base).
    target : (3,) world point it goes to. target_kind : "ground", "cloud" or "air".
    seed : seeds the shape and the re-strokes' spacing (the default, 2, is a bolt of 283
        segments, the paper's 287; seeds 0-19 average 286).
    segment_length : world length of one segment (a leader step), about; > 0.
    jaggedness : midpoint displacement over chord length, in [0, 0.3]; 0 is straight. The
        channel's length grows as segments^(log2 q), q = E[sqrt(1 + 4 j^2 X)]: at the
        default size 0.3 makes a main channel of ~1,200 segments, a tangle; 0.09 makes 115.
    branch_probability : chance that a branch forks at each vertex of a channel, [0, 1].
    branch_angle : mean angle in degrees between a branch and its parent's way ahead,
        [0, 90]; each fork's angle is uniform in [0.5, 1.5] times it.
    branch_length : a branch's chord over the parent's chord from the fork to its end,
        mean (each is uniform in [0.5, 1.5] times it), in [0, 1].
    generations : most generations of branches (0: the main channel alone).
    radius : world radius of the main channel (the falloff's width); > 0.
    radius_ratio : a branch's radius over its parent's, in (0, 1].
    intensity : W/(sr m) RGB luminance of the main channel's radiant intensity per unit
        length at the return stroke's peak, >= 0.
    intensity_ratio : a branch's intensity over its parent's, in [0, 1].
    colour : linear RGB, >= 0, scaled to luminance 1 (the hue; intensity sets brightness).
    leader_speed : world units of channel grown per second, > 0.
    leader_brightness : the leader's glow over the return stroke's intensity, [0, 1].
    start_time : seconds at which the leader leaves ``start``.
    return_stroke_time : seconds a stroke's flash lasts, > 0.
    restrokes : strokes after the first, integer >= 0.
    restroke_interval : mean seconds between strokes, > 0.
    restroke_jitter : each spacing is scaled by a seeded factor in [1 - j, 1 + j], [0, 1).
    restroke_brightness : a re-stroke's intensity over the first's, [0, 1].
    fade_time : seconds the last stroke takes to fade to dark, > 0.
    margin : world units added to every side of the segments' box beyond their radii,
        room for the renderer's glow, >= 0.
    """

    start: tuple = (0.0, 1.0, 0.0)
    target: tuple = (0.2, 0.0, 0.0)
    target_kind: str = "ground"
    seed: int = 2
    segment_length: float = 0.011
    jaggedness: float = 0.09
    branch_probability: float = 0.06
    branch_angle: float = 35.0
    branch_length: float = 0.35
    generations: int = 3
    radius: float = 0.004
    radius_ratio: float = 0.6
    intensity: float = 1.0
    intensity_ratio: float = 0.4
    colour: tuple = DEFAULT_COLOUR
    leader_speed: float = 6.0
    leader_brightness: float = 0.05
    start_time: float = 0.0
    return_stroke_time: float = 0.04
    restrokes: int = 3
    restroke_interval: float = 0.06
    restroke_jitter: float = 0.5
    restroke_brightness: float = 0.5
    fade_time: float = 0.25
    margin: float = 0.1

    def __post_init__(self):
        for key in ("start", "target"):
            _set(self, key, vec3(getattr(self, key), key, "lightning"))
        if not np.linalg.norm(self.target - self.start) > 0:
            raise ValueError(f"lightning 'target' must differ from 'start', both are {self.start.tolist()}")
        if self.target_kind not in TARGET_KINDS:
            raise ValueError(f"lightning 'target_kind' must be one of {list(TARGET_KINDS)}, got {self.target_kind!r}")
        if self.target_kind == "ground" and not self.start[1] > self.target[1]:
            raise ValueError(f"lightning 'start' must be above a ground 'target' (y up): start y {self.start[1]:g}, "
                             f"target y {self.target[1]:g}")
        for key in ("seed", "generations", "restrokes"):
            _set(self, key, _count(getattr(self, key), key))
        # key, lower bound, upper bound, lower excluded, upper excluded
        for key, lo, hi, *open_ in (
                ("segment_length", 0, np.inf, True), ("jaggedness", 0, 0.3, False),
                ("branch_probability", 0, 1, False), ("branch_angle", 0, 90, False),
                ("branch_length", 0, 1, False), ("radius", 0, np.inf, True), ("radius_ratio", 0, 1, True),
                ("intensity", 0, np.inf, False), ("intensity_ratio", 0, 1, False),
                ("leader_speed", 0, np.inf, True), ("leader_brightness", 0, 1, False),
                ("start_time", -np.inf, np.inf, False), ("return_stroke_time", 0, np.inf, True),
                ("restroke_interval", 0, np.inf, True), ("restroke_jitter", 0, 1, False, True),
                ("restroke_brightness", 0, 1, False), ("fade_time", 0, np.inf, True),
                ("margin", 0, np.inf, False)):
            _set(self, key, _number(getattr(self, key), key, lo, hi, *open_))
        colour = vec3(self.colour, "colour", "lightning")
        if np.any(colour < 0) or not colour @ LUMINANCE > 0:
            raise ValueError(f"lightning 'colour' must be 3 numbers >= 0 with some luminance, got {self.colour!r}")
        _set(self, "colour", colour / (colour @ LUMINANCE))
        if self._segment_count(np.linalg.norm(self.target - self.start)) > MAX_MAIN_SEGMENTS:
            raise ValueError(f"lightning 'segment_length' {self.segment_length:g} is too small for a bolt "
                             f"{np.linalg.norm(self.target - self.start):g} long at jaggedness {self.jaggedness:g}: "
                             f"over {MAX_MAIN_SEGMENTS} segments in its main channel")
        _set(self, "_tree", None)
        _set(self, "_clusters", {})

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The config keys a Lightning takes."""
        return tuple(f.name for f in fields(cls))

    # -- geometry (once) ----------------------------------------------------------------
    def _segment_count(self, chord: float) -> int:
        """Segments for a chord so that they come out ``segment_length`` long: each level of
        displacement lengthens the path by q = E[sqrt(1 + 4 j^2 X)], so n segments of a chord
        c are c q^log2(n) long, and n = (c / segment_length)^(1 / (1 - log2 q))."""
        exponent = 1.0 / (1.0 - np.log2(_stretch(self.jaggedness)))
        return max(1, int(round((chord / self.segment_length) ** exponent)))

    def tree(self) -> dict:
        """The bolt's geometry, built on first use: a dict of float64 / int32 arrays, N
        segments in an order where every parent comes before its children (the main
        channel first, from the start):
        start, end (N, 3) world points; parent (N,) int32 (-1 for the first); generation
        (N,) int32; length (N,) world length; arrival (N,) world length of channel from
        the start to the segment's end along the tree (when the leader reaches it)."""
        if self._tree is None:
            _set(self, "_tree", self._build())
        return self._tree

    def _build(self) -> dict:
        rng = np.random.default_rng([self.seed, 0])
        ground = self.target[1] if self.target_kind == "ground" else -np.inf
        chord = np.linalg.norm(self.target - self.start)
        end = self.target
        if self.target_kind == "air":
            end = end + self.jaggedness * chord * (rng.normal(size=2) @ _perpendicular(self.target - self.start))
        main = _displaced(rng, self.start, end, self._segment_count(chord), self.jaggedness)
        main[1:-1, 1] = np.maximum(main[1:-1, 1], ground)
        starts, ends, parents, gens, arrivals = [], [], [], [], []
        count, reach = 0, None
        # (channel points (m+1, 3), parent segment, generation, arrival at its first point)
        todo = deque([(main, -1, 0, 0.0)])
        while todo:
            pts, parent, gen, arrival0 = todo.popleft()
            arrival = arrival0 + np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))
            if reach is None:
                reach = arrival[-1]  # the main channel: the leader connects when it is grown
            m = int(np.searchsorted(arrival, reach, side="right"))
            if m == 0:
                continue
            starts.append(pts[:m])
            ends.append(pts[1:m + 1])
            parents.append(np.concatenate([[parent], count + np.arange(m - 1)]))
            gens.append(np.full(m, gen))
            arrivals.append(arrival[:m])
            if gen < self.generations:
                # p (m - 1) forks rounded at random, at vertices drawn uniformly: each vertex
                # forks with chance p, with less spread in the count than a coin per vertex
                forks = int(self.branch_probability * (m - 1) + rng.random())
                for j in np.sort(rng.choice(m - 1, forks, replace=False)) + 1:
                    branch = self._branch(rng, pts[j], pts[-1], pts[j] - pts[j - 1], ground)
                    if branch is not None:
                        todo.append((branch, count + j - 1, gen + 1, arrival[j - 1]))
            count += m
        start, end = np.vstack(starts), np.vstack(ends)
        tree = dict(start=start, end=end, parent=np.concatenate(parents).astype(np.int32),
                    generation=np.concatenate(gens).astype(np.int32),
                    length=np.linalg.norm(end - start, axis=1), arrival=np.concatenate(arrivals))
        for a in tree.values():
            a.flags.writeable = False  # the cache every frame reads
        return tree

    def _branch(self, rng, fork, parent_end, incoming, ground) -> np.ndarray | None:
        """(m+1, 3) points of a branch from ``fork``, aimed off the parent's way ahead; None
        for a branch of no length."""
        ahead = parent_end - fork
        span = np.linalg.norm(ahead)
        if span < 1e-9 * self.segment_length:  # a fork at the parent's very end: go on as it came
            ahead, span = incoming, np.linalg.norm(incoming)
        ahead = ahead / span
        angle = np.radians(self.branch_angle) * rng.uniform(0.5, 1.5)
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        aim = np.cos(angle) * ahead + np.sin(angle) * (np.array([np.cos(azimuth), np.sin(azimuth)])
                                                       @ _perpendicular(ahead))
        length = self.branch_length * rng.uniform(0.5, 1.5) * span
        end = fork + aim * length
        end[1] = max(end[1], ground)
        if not np.linalg.norm(end - fork) > 0:
            return None
        pts = _displaced(rng, fork, end, self._segment_count(np.linalg.norm(end - fork)), self.jaggedness)
        pts[1:, 1] = np.maximum(pts[1:, 1], ground)
        return pts

    # -- time ---------------------------------------------------------------------------
    @property
    def connect_time(self) -> float:
        """Seconds at which the leader reaches the end of the main channel: the return stroke."""
        t = self.tree()
        return self.start_time + float(t["arrival"][t["generation"] == 0][-1]) / self.leader_speed

    def stroke_times(self) -> np.ndarray:
        """(restrokes + 1,) float64 seconds of the return stroke and each re-stroke."""
        rng = np.random.default_rng([self.seed, 1])
        gaps = self.restroke_interval * rng.uniform(1.0 - self.restroke_jitter, 1.0 + self.restroke_jitter,
                                                    self.restrokes)
        return self.connect_time + np.concatenate([[0.0], np.cumsum(gaps)])

    def _strokes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stroke times (K,), amplitudes (K,) and flash durations (K,)."""
        times = self.stroke_times()
        amplitude = np.full(len(times), self.restroke_brightness)
        amplitude[0] = 1.0
        duration = np.full(len(times), self.return_stroke_time)
        duration[-1] = self.fade_time
        return times, amplitude, duration

    def _glow(self, time: float) -> np.ndarray:
        """(N,) each segment's intensity at the instant ``time`` over its return-stroke peak."""
        t = self.tree()
        if time < self.connect_time:
            grown = t["arrival"] <= self.leader_speed * (time - self.start_time)
            return np.where(grown, self.leader_brightness, 0.0)
        times, amplitude, duration = self._strokes()
        x = np.clip((time - times) / duration, 0.0, 1.0)
        flash = amplitude * np.where(time >= times, (1.0 - x) ** 3, 0.0)
        return np.where(t["generation"] == 0, flash.sum(), flash[0])

    def _exposure(self, time: float) -> np.ndarray:
        """(N,) the integral of :meth:`_glow` from -infinity to ``time`` (seconds): the
        leader's glow from each segment's growth to the stroke, plus the integral of each
        flash, duration / 4 * (1 - (1 - u / duration)^4)."""
        t = self.tree()
        grow = self.start_time + t["arrival"] / self.leader_speed
        leader = self.leader_brightness * np.clip(time - grow, 0.0, self.connect_time - grow)
        times, amplitude, duration = self._strokes()
        x = np.clip((time - times) / duration, 0.0, 1.0)
        flash = amplitude * duration / 4.0 * (1.0 - (1.0 - x) ** 4)
        return leader + np.where(t["generation"] == 0, flash.sum(), flash[0])

    def brightness(self, time: float, shutter: float = 0.0) -> np.ndarray:
        """(N,) float64: each segment's intensity over its return-stroke peak (module doc),
        at the instant ``time`` or, for ``shutter`` > 0 (seconds), averaged over the
        exposure [time, time + shutter] as a camera sees it (exactly: the glow's integral
        is closed-form), so a flash shorter than a frame is neither missed nor caught at a
        random phase."""
        time = float(time)
        shutter = _number(shutter, "shutter", 0, np.inf, False)
        if shutter == 0.0:
            return self._glow(time)
        return (self._exposure(time + shutter) - self._exposure(time)) / shutter

    def emission(self, time: float, shutter: float = 0.0) -> np.ndarray:
        """(N, 3) float64 W/(sr m): each segment's RGB radiant intensity per unit length at
        ``time`` (averaged over ``shutter`` seconds, see :meth:`brightness`)."""
        t = self.tree()
        level = self.intensity * self.intensity_ratio ** t["generation"] * self.brightness(time, shutter)
        return level[:, None] * self.colour

    def segments(self, time: float = 0.0, shutter: float = 0.0) -> Segments:
        """The bolt at ``time`` seconds as :class:`Segments` (emission 0 where not grown or
        dark; averaged over the exposure [time, time + shutter] for a shutter > 0, seconds).
        Its box holds every segment's capsule (radius) plus ``margin``, the same box at
        every time."""
        t = self.tree()
        radius = self.radius * self.radius_ratio ** t["generation"]
        pad = (radius + self.margin)[:, None]
        lo = np.minimum(t["start"], t["end"]) - pad
        hi = np.maximum(t["start"], t["end"]) + pad
        return Segments(start=t["start"], end=t["end"], radius=radius, emission=self.emission(time, shutter),
                        parent=t["parent"], generation=t["generation"], bbox_min=lo.min(axis=0),
                        bbox_max=hi.max(axis=0))

    # -- light for the cloud ------------------------------------------------------------
    def point_lights(self, time: float, count: int, shutter: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The channel's light at ``time`` (averaged over ``shutter`` seconds, as
        :meth:`segments`) as ``count`` point lights (fewer if the bolt has fewer segments),
        for lighting a cloud.

        Segments are clustered once per count by k-means on their midpoints weighted by
        their power at the return stroke (so more lights where more light is); at each
        time a light holds its segments' emitted power, 4 pi J = sum 4 pi I L (conserved
        exactly), and sits at their power-weighted mean position (the cluster's centre
        where they are dark).

        Returns positions (K, 3) float64 world points, intensity (K, 3) float64 RGB
        radiant intensity (W/sr); zero while the bolt is dark.
        """
        count = _count(count, "count")
        if count < 1:
            raise ValueError(f"lightning point lights 'count' must be >= 1, got {count}")
        t = self.tree()
        mid = 0.5 * (t["start"] + t["end"])
        k = min(count, len(mid))
        if k not in self._clusters:
            peak = self.intensity_ratio ** t["generation"] * t["length"]
            self._clusters[k] = _weighted_kmeans(mid, peak + 1e-12 * peak.max(), k,
                                                 np.random.default_rng([self.seed, 2, k]))
        labels, centres = self._clusters[k]
        power = self.emission(time, shutter) * t["length"][:, None]  # (N, 3) W/sr
        intensity = np.stack([np.bincount(labels, power[:, c], k) for c in range(3)], axis=1)
        weight = power @ LUMINANCE
        total = np.bincount(labels, weight, k)
        summed = np.stack([np.bincount(labels, weight * mid[:, c], k) for c in range(3)], axis=1)
        lit = total > 0
        positions = centres.copy()
        positions[lit] = summed[lit] / total[lit, None]
        return positions, intensity


# -- helpers -------------------------------------------------------------------------------
def _set(obj, name, value):
    object.__setattr__(obj, name, value)  # a frozen dataclass: its cache and normalised fields


def _count(value, key: str) -> int:
    whole = isinstance(value, (int, np.integer)) or (
        isinstance(value, (float, np.floating)) and np.isfinite(value) and value == int(value))
    if isinstance(value, bool) or not whole or value < 0:
        raise ValueError(f"lightning '{key}' must be an integer >= 0, got {value!r}")
    return int(value)


def _number(value, key: str, lo: float, hi: float, lo_open: bool, hi_open: bool = False) -> float:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    if ok:
        value = float(value)
        ok = (np.isfinite(value) and (value > lo if lo_open else value >= lo)
              and (value < hi if hi_open else value <= hi))
    if not ok:
        if np.isfinite(hi):
            where = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        elif np.isfinite(lo):
            where = f"{'>' if lo_open else '>='} {lo:g}"
        else:
            where = "finite"
        raise ValueError(f"lightning '{key}' must be a number {where}, got {value!r}")
    return value


LAGUERRE = np.polynomial.laguerre.laggauss(64)  # nodes, weights of integral e^(-y) f(y) dy


def _stretch(jaggedness: float) -> float:
    """E[sqrt(1 + 4 j^2 X)], X ~ chi-squared(2) (density e^(-x/2) / 2): how much one level of
    midpoint displacement lengthens a path (Gauss-Laguerre in y = x / 2, to 1e-12 for j <= 0.3)."""
    y, w = LAGUERRE
    return float(w @ np.sqrt(1.0 + 8.0 * jaggedness ** 2 * y))


def _perpendicular(direction: np.ndarray) -> np.ndarray:
    """(..., 2, 3) two orthonormal vectors perpendicular to each of ``direction`` (..., 3)."""
    d = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    helper = np.eye(3)[np.argmin(np.abs(d), axis=-1)]  # the axis least along d: a well-conditioned cross
    u = _cross(d, helper)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return np.stack([u, _cross(d, u)], axis=-2)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (np.cross costs 10x more on small arrays)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _displaced(rng: np.random.Generator, p0: np.ndarray, p1: np.ndarray, n: int, jaggedness: float) -> np.ndarray:
    """(n+1, 3) random midpoint displacement from p0 to p1 (module doc), any n >= 1: interval
    [a, b] is cut at m = (a + b) // 2, the point at fraction f of its chord moved by a
    Gaussian perpendicular to it of deviation 2 jaggedness |chord| sqrt(f (1 - f)) per
    axis (a Brownian bridge's spread, jaggedness |chord| at the middle), level by level."""
    pts = np.zeros((n + 1, 3))
    pts[0], pts[n] = p0, p1
    a, b = np.array([0]), np.array([n])
    while True:
        split = b - a >= 2
        a, b = a[split], b[split]
        if not len(a):
            return pts
        m = (a + b) // 2
        f = (m - a) / (b - a)
        chord = pts[b] - pts[a]
        length = np.linalg.norm(chord, axis=1)
        sigma = 2.0 * jaggedness * length * np.sqrt(f * (1.0 - f))
        offset = np.einsum("kj,kjc->kc", rng.normal(size=(len(m), 2)), _perpendicular(chord))
        pts[m] = pts[a] + f[:, None] * chord + sigma[:, None] * offset
        a, b = np.concatenate([a, m]), np.concatenate([m, b])


def _weighted_kmeans(x: np.ndarray, w: np.ndarray, k: int, rng: np.random.Generator):
    """Lloyd's k-means of points x (N, 3) with weights w (N,) > 0 into k <= N clusters,
    seeded by k-means++; an emptied cluster takes the point farthest (weighted) from its
    centre. Returns labels (N,) int64, centres (k, 3) float64."""
    n = len(x)
    centres = np.empty((k, 3))
    centres[0] = x[rng.choice(n, p=w / w.sum())]
    d2 = np.sum((x - centres[0]) ** 2, axis=1)
    for i in range(1, k):
        p = w * d2
        centres[i] = x[rng.choice(n, p=p / p.sum())] if p.sum() > 0 else x[i]
        d2 = np.minimum(d2, np.sum((x - centres[i]) ** 2, axis=1))
    labels = np.full(n, -1)
    for _ in range(KMEANS_ITERATIONS):
        dist = np.sum((x[:, None, :] - centres[None]) ** 2, axis=2)
        new = np.argmin(dist, axis=1)
        for empty in np.flatnonzero(np.bincount(new, minlength=k) == 0):
            cost = w * dist[np.arange(n), new]
            crowded = np.bincount(new, minlength=k)[new] > 1
            new[np.argmax(np.where(crowded, cost, -1.0))] = empty
        if np.array_equal(new, labels):
            break
        labels = new
        total = np.bincount(labels, w, k)
        centres = np.stack([np.bincount(labels, w * x[:, c], k) for c in range(3)], axis=1) / total[:, None]
    return labels, centres
