"""Keyframed config values: interpolation against closed forms, and every kind of table
animating through the one resolution step of the config layer."""
import copy

import numpy as np
import pytest

from skyfire.pipelines import keyframes
from skyfire.pipelines.config import load_config
from skyfire.pipelines.volume_types import VOLUME_TYPES, volume_type

from .test_config import BASE, config_error, write_config


def keys(*pairs, interp="linear"):
    return {"keys": [list(p) for p in pairs], "interp": interp}


def test_linear_and_hold_are_their_closed_forms():
    spec = keys((1, 0.0), (5, 8.0), (7, 2.0))
    assert [keyframes.value_at(spec, f) for f in (0, 1, 2, 5, 6, 7, 9)] == [0.0, 0.0, 2.0, 8.0, 5.0, 2.0, 2.0]
    spec["interp"] = "hold"
    assert [keyframes.value_at(spec, f) for f in (0, 1, 4, 5, 6, 7, 9)] == [0.0, 0.0, 0.0, 8.0, 8.0, 2.0, 2.0]
    vec = keys((10, [0.0, 1.0, -8.0]), (20, [2.0, 1.0, -6.0]))
    assert keyframes.value_at(vec, 15) == [1.0, 1.0, -7.0]


def test_smooth_is_cubic_hermite_with_catmull_rom_tangents():
    # two keys: zero end tangents make it the smoothstep 3s^2 - 2s^3
    spec = keys((0, 1.0), (10, 3.0), interp="smooth")
    for f in range(11):
        s = f / 10
        assert keyframes.value_at(spec, f) == pytest.approx(1 + 2 * (3 * s**2 - 2 * s**3), abs=1e-12)
    # keys on a parabola, unevenly spaced: the inner tangent is (p2 - p0) / (t2 - t0)
    t = np.array([0, 4, 10])
    p = (t / 10.0) ** 2
    spec = {"keys": [[int(a), float(b)] for a, b in zip(t, p)], "interp": "smooth"}
    m1 = (p[2] - p[0]) / (t[2] - t[0])
    for f in (1, 2, 3):
        s = f / 4
        want = (2 * s**3 - 3 * s**2 + 1) * p[0] + (-2 * s**3 + 3 * s**2) * p[1] + (s**3 - s**2) * 4 * m1
        assert keyframes.value_at(spec, f) == pytest.approx(want, abs=1e-12)


def test_smooth_passes_through_its_keys_with_a_continuous_slope():
    spec = keys((1, [0.0, 1.0, -8.0]), (12, [2.0, 1.5, -6.0]), (30, [-1.0, 0.0, -7.0]), (31, [0.0, 0.0, 0.0]),
                interp="smooth")
    for frame, value in spec["keys"]:
        assert keyframes.value_at(spec, frame) == value
    # C1: the slope just before an inner key equals the slope just after it
    for frame in (12, 30):
        h = 1e-5
        left = (np.array(keyframes.value_at(spec, frame)) - keyframes.value_at(spec, frame - h)) / h
        right = (np.array(keyframes.value_at(spec, frame + h)) - keyframes.value_at(spec, frame)) / h
        np.testing.assert_allclose(left, right, atol=1e-3)


def test_resolve_replaces_keyframes_at_any_depth_and_leaves_the_input():
    table = {"phase": {"type": "hg", "g": keys((1, 0.0), (3, 0.8))}, "lobes": [{"w": keys((1, 1.0), (3, 3.0))}],
             "name": "a", "up": [0.0, 1.0, 0.0]}
    before = copy.deepcopy(table)
    assert keyframes.resolve(table, 2) == {"phase": {"type": "hg", "g": 0.4}, "lobes": [{"w": 2.0}], "name": "a",
                                           "up": [0.0, 1.0, 0.0]}
    assert table == before


def test_config_keyframes_every_table_kind(tmp_path):
    """Camera, light, volume material, nested phase table and render settings animate
    through the same resolution; a registered volume type's own keys too."""
    calls = []

    @volume_type("test_ramp", keys={"peak": "number", "n": "integer"}, required=("peak",))
    def ramp(table, frame, time, config_dir, box):
        calls.append((frame, table["peak"], table["n"]))
        return np.full((table["n"],) * 3, table["peak"], np.float32)

    try:
        data = copy.deepcopy(BASE)
        data["animation"] = {"frames": "1-3"}
        data["camera"]["position"] = keys((1, [0.0, 0.0, -4.0]), (3, [2.0, 0.0, -4.0]))
        data["camera"]["fov_y"] = keys((1, 30.0), (3, 50.0), interp="smooth")
        data["render"] = {"step": keys((1, 1.0), (2, 0.5), interp="hold"), "background": keys((1, 0.0), (3, 1.0))}
        data["lights"][0]["irradiance"] = keys((1, [3.0, 3.0, 3.0]), (3, [6.0, 0.0, 3.0]))
        data["volumes"][0]["sigma_t"] = keys((2, 8.0), (3, 2.0))
        data["volumes"][0]["phase"] = {"type": "hg", "g": keys((1, 0.0), (3, 0.6))}
        data["volumes"].append({"type": "test_ramp", "peak": keys((1, 1.0), (3, 5.0)),
                                "n": keys((1, 2), (3, 4), interp="hold"),
                                "bbox_min": [0.0, 0.0, 0.0], "bbox_max": [1.0, 1.0, 1.0]})
        config = load_config(write_config(tmp_path, data))
        scene, settings = config.scene(2)
        np.testing.assert_array_equal(scene.camera.position, [1.0, 0.0, -4.0])
        assert scene.camera.fov_y == pytest.approx(40.0)
        assert settings.step == 0.5 and config.scene(1)[1].step == 1.0
        np.testing.assert_array_equal(scene.background, [0.5, 0.5, 0.5])
        np.testing.assert_array_equal(scene.lights[0].irradiance, [4.5, 1.5, 3.0])
        assert [config.scene(f)[0].volumes[0].material.sigma_t for f in (1, 2, 3)] == [8.0, 8.0, 2.0]
        assert scene.volumes[0].material.phase.lobes[0].g == pytest.approx(0.3)
        np.testing.assert_array_equal(scene.volumes[1].channels["density"], np.full((2, 2, 2), 3.0, np.float32))
        assert config.scene(3)[0].volumes[1].shape == (4, 4, 4)
        assert (2, 3.0, 2) in calls and (3, 5.0, 4) in calls
        # a frame is a pure function of the file and its number: any order, same scene
        a, b = config.scene(3)[0], load_config(config.path).scene(3)[0]
        np.testing.assert_array_equal(a.camera.position, b.camera.position)
    finally:
        del VOLUME_TYPES["test_ramp"]


@pytest.mark.parametrize("edit, fragments", [
    (lambda d: d["camera"].update(fov_y={"keys": [[1, 30.0], [1, 40.0]]}),
     ["[camera] 'fov_y'", "keyframes", "increase strictly"]),
    (lambda d: d["camera"].update(fov_y={"keys": [[1, 30.0]], "interp": "cubic"}),
     ["[camera] 'fov_y'", "'interp'", "smooth"]),
    (lambda d: d["camera"].update(position={"keys": [[1, [0.0, 0.0]], [2, [0.0, 0.0, 1.0]]]}),
     ["[camera] 'position'", "key 1", "3 finite numbers"]),
    (lambda d: d["camera"].update(fov_y={"keys": [[1.5, 30.0]]}), ["[camera] 'fov_y'", "whole frame number"]),
    (lambda d: d["camera"].update(fov_y={"keys": []}), ["[camera] 'fov_y'", "non-empty"]),
    (lambda d: d["lights"][0].update(irradiance={"keys": [[1, 3.0], [2, [3.0, 3.0, 3.0]]]}),
     ["[[lights]] #1 'irradiance'", "same shape"]),
    (lambda d: d["camera"].update(width={"keys": [[1, 16], [3, 32]]}), ["[camera] 'width'", 'interp = "hold"']),
    (lambda d: d.update(output={"exposure": {"keys": [[1, 0.0], [3, 1.0]]}}),
     ["[output] 'exposure'", "cannot be keyframed"]),
    (lambda d: d["volumes"][0].update(blend={"keys": [[1, 0.0]]}), ["'blend'", "only numbers"]),
    (lambda d: d["volumes"][0].update(sigma_t={"keys": [[1, 1.0], [3, -1.0]]}),
     ["[[volumes]] #1 'sigma_t'", ">= 0", "(at frame 3)"]),
])
def test_bad_keyframes(tmp_path, edit, fragments):
    data = copy.deepcopy(BASE)
    data["animation"] = {"frames": "1-3"}
    edit(data)
    msg = config_error(write_config(tmp_path, data))
    for fragment in fragments:
        assert fragment in msg, msg
