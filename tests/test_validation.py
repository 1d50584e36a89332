"""Validation as a new user meets it: every problem in one pass, includes, sizes that
cannot fit, `skyfire validate`, and random mutations of the example configs (hypothesis)
that must end in a clean error or a good config, never a traceback."""
import copy
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from skyfire.pipelines.cli import main
from skyfire.pipelines.config import ConfigError, load_config

from .test_config import BASE, config_error, toml_dumps, write_config

REPO = Path(__file__).resolve().parents[1]


def test_every_problem_is_reported_in_one_pass(tmp_path):
    data = copy.deepcopy(BASE)
    data["camera"]["fov"] = 30.0                       # unknown key
    data["render"] = {"step": "fine"}                  # wrong type
    data["lights"][0]["irradiance"] = -1.0             # out of range (the dataclass's check)
    data["volumes"][0]["file"] = "missing.npy"         # missing file
    data["volumes"].append({**BASE["volumes"][0], "sigma_t": -2.0})
    data["animation"] = {"frames": "5-1"}              # bad frame range
    problems = pytest.raises(ConfigError, load_config, write_config(tmp_path, data)).value.problems
    expected = ["[camera] 'fov': unknown key (did you mean 'fov_y'?)", "[render] 'step': must be a finite number",
                "[[lights]] #1 'irradiance'", "[[volumes]] #1 'file': no such file", "missing.npy",
                "[[volumes]] #2 'sigma_t': must be a finite number >= 0", "[animation] 'frames'"]
    text = "\n".join(problems)
    for fragment in expected:
        assert fragment in text, text
    assert len(problems) == 6 and all(p.startswith(f"{tmp_path / 'scene.toml'}: ") for p in problems)


def test_cli_prints_one_line_per_problem(tmp_path, capsys):
    data = copy.deepcopy(BASE)
    data["camera"]["fov"] = 30.0
    data["volumes"][0]["sigma_t"] = -1.0
    status = main(["validate", str(write_config(tmp_path, data))])
    out, err = capsys.readouterr()
    assert status == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 2 and all(line.startswith("skyfire: error: ") for line in lines)
    assert "'fov'" in lines[0] and "'sigma_t'" in lines[1] and "Traceback" not in err


def test_validate_renders_nothing(tmp_path, capsys):
    path = write_config(tmp_path, {**BASE, "animation": {"frames": "1-4"}})
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{path}: ok (4 frames 1-4, 1 lights, 1 volumes")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("edit, fragments", [
    (lambda d: d["camera"].update(width=1_000_000_000_000),
     ["[camera] 'width': a 1000000000000x12 frame needs about", "more than this machine's"]),
    (lambda d: d["camera"].update(height=2**62, width=2**62), ["[camera] 'width'", "PiB"]),
    (lambda d: d.update(volumes=[{"type": "cloud", "count": 50, "resolution": 100_000, "bbox_min": [-1.0, -1.0, -1.0],
                                  "bbox_max": [1.0, 1.0, 1.0]}]),
     ["[[volumes]] #1 'resolution': a 100000x100000x100000 grid needs about", "more than this machine's"]),
])
def test_sizes_that_cannot_fit_are_errors_before_any_work(tmp_path, edit, fragments):
    data = copy.deepcopy(BASE)
    edit(data)
    msg = config_error(write_config(tmp_path, data))
    for fragment in fragments:
        assert fragment in msg, msg


def test_include_shares_tables_and_later_keys_override(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    np.save(shared / "density.npy", np.ones((3, 3, 3), np.float32))
    (shared / "rig.toml").write_text(toml_dumps({
        "camera": {"position": [0.0, 0.0, -4.0], "look_at": [0.0, 0.0, 0.0], "width": 16, "height": 12,
                   "fov_y": 40.0},
        "lights": BASE["lights"],
        "volumes": [{**BASE["volumes"][0], "file": "density.npy"}]}))
    shot = tmp_path / "shot.toml"
    shot.write_text('include = "shared/rig.toml"\n' + toml_dumps({"camera": {"fov_y": 25.0}}))
    config = load_config(shot)
    scene, _ = config.scene(1)
    assert scene.camera.fov_y == 25.0 and scene.camera.width == 16     # key by key
    np.testing.assert_array_equal(scene.volumes[0].channels["density"], np.ones((3, 3, 3)))  # its file beside rig.toml
    assert config.output.path == tmp_path / "out" / "frame.####.exr"  # the shot's folder
    # a problem in the included file is reported there; one in the shot, in the shot
    (shared / "rig.toml").write_text((shared / "rig.toml").read_text().replace("sigma_t = 8.0", "sigma_t = -8.0"))
    shot.write_text('include = "shared/rig.toml"\n' + toml_dumps({"camera": {"fov_y": 250.0}}))
    problems = pytest.raises(ConfigError, load_config, shot).value.problems
    assert sorted(problems) == sorted([f"{shot}: [camera] 'fov_y': must be in (0, 180) degrees, got 250.0",
                                       f"{shared / 'rig.toml'}: [[volumes]] #1 'sigma_t': must be a finite "
                                       "number >= 0, got -8.0"])
    shot.write_text('include = "shot.toml"\n')
    assert "includes itself" in config_error(shot)
    shot.write_text('include = "nothere.toml"\n')
    assert config_error(shot) == f"{shot}: 'include': no such config file: {tmp_path / 'nothere.toml'}"


# -- random mutations of the example configs (what a new user types) -----------------------

def _example(path: Path) -> dict:
    """An example config, its clouds and explosions shrunk so that building them takes
    milliseconds (the mutations are of the keys, not of the sizes), its relative paths made
    absolute."""
    data = tomllib.loads(path.read_text())
    if "include" in data:
        data["include"] = str(path.parent / data["include"])
    for table in data.get("volumes", []):
        if table.get("type") in ("cloud", "explosion"):
            table.update(count=min(table.get("count", 400), 400), resolution=24, noise_size=16, noise_octaves=3)
        for key in ("file", "mesh"):
            if key in table:
                table[key] = str(path.parent / table[key])
    return data


EXAMPLES = {p.name: _example(p) for p in sorted((REPO / "configs").glob("*.toml"))}
VALUES = st.one_of(
    st.none(),  # deletes the key
    st.booleans(), st.integers(-3, 3), st.sampled_from([0, 10**12, 2**63 - 1, -(2**63), 65536, 2**31]),
    st.floats(allow_nan=True, allow_infinity=True, width=64), st.sampled_from([0.0, -1.0, 1e300, 0.5, 181.0]),
    st.text(max_size=6), st.sampled_from(["hg", "cloud", "zbuffer", "mix", "nothere.npy", "out/x.####.exr", "1-3"]),
    st.lists(st.floats(-10, 10), min_size=0, max_size=4),
    st.lists(st.integers(-2, 10**6), min_size=3, max_size=3),
    st.sampled_from([{"keys": [[1, 0.5], [3, 2.0]], "interp": "smooth"}, {"keys": [[1, [0.0, 1.0, 2.0]]]},
                     {"keys": "x"}, {"type": "hg", "g": 2.0}, {}, [{}], {"frames": "1-3"}]),
)


def _paths(value, prefix=()):
    """Every key path in a config, tables and array elements included."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            if isinstance(v, dict):
                yield prefix + (i,)
                yield from _paths(v, prefix + (i,))


@st.composite
def mutated(draw):
    name = draw(st.sampled_from(sorted(EXAMPLES)))
    data = copy.deepcopy(EXAMPLES[name])
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(data))
        path = draw(st.sampled_from(paths)) if paths else ("camera",)
        if draw(st.booleans()) and isinstance(_get(data, path[:-1]), dict):
            path = path[:-1] + (draw(st.sampled_from(["colour", "fov", "sigma", "keys", "type", "frames"])),)
        value = copy.deepcopy(draw(VALUES))  # sampled tables are shared: a later mutation must not change them
        parent = _get(data, path[:-1])
        if value is None:
            if isinstance(parent, dict):
                parent.pop(path[-1], None)
            elif len(parent) > path[-1]:
                del parent[path[-1]]
        else:
            parent[path[-1]] = value
    return name, data


def _get(data, path):
    for k in path:
        data = data[k]
    return data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(mutated())
def test_random_mutations_validate_or_fail_cleanly(tmp_path, case):
    name, data = case
    path = tmp_path / name
    try:
        path.write_text(toml_dumps(data))
        tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, TypeError, ValueError):
        return  # not TOML the user could have written (e.g. a table in a mixed array)
    try:
        config = load_config(path)
    except ConfigError as e:
        # one line each, naming the config (or the one it includes) that holds the problem
        assert e.problems and all(p.partition(": ")[0].endswith(".toml") and "\n" not in p
                                  for p in e.problems), e.problems
        assert "Traceback" not in str(e)
        return
    # a config that validates builds every frame
    config.check(config.frames)
    json.dumps(config.hash())
    assert not math.isnan(config.fps)
