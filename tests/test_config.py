"""Config files -> Config -> (Scene, RenderSettings): values, paths, frames, errors, registry."""
import copy
import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from skyfire.pipelines.config import KINDS, ConfigError, load_config, parse_frames
from skyfire.pipelines.volume_types import VOLUME_TYPES, volume_type
from skyfire.render import AmbientLight, DirectionalLight, PointLight

REPO = Path(__file__).resolve().parents[1]

BASE = {
    "camera": {"position": [0.0, 0.0, -4.0], "look_at": [0.0, 0.0, 0.0], "width": 16, "height": 12},
    "lights": [{"type": "directional", "direction": [0.0, -1.0, 0.0], "irradiance": [3.0, 3.0, 3.0]}],
    "volumes": [{"type": "grid", "file": "density.npy", "bbox_min": [-1.0, -1.0, -1.0],
                 "bbox_max": [1.0, 1.0, 1.0], "sigma_t": 8.0, "phase": {"type": "hg", "g": 0.3}}],
}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float, str)):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(_toml_value, v)) + "]"
    return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"


def toml_dumps(data: dict) -> str:
    """Enough TOML for these tests: top-level keys, tables and arrays of tables."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(t, dict) for t in v))]
    for k, v in data.items():
        tables = [(f"[{k}]", v)] if isinstance(v, dict) else (
            [(f"[[{k}]]", t) for t in v] if isinstance(v, list) and v and all(isinstance(t, dict) for t in v) else [])
        for head, table in tables:
            lines += ["", head] + [f"{key} = {_toml_value(x)}" for key, x in table.items()]
    return "\n".join(lines) + "\n"


def blob(n: int = 9) -> np.ndarray:
    """(n, n, n) float32 gaussian blob, peak 1."""
    c = (np.arange(n) + 0.5) / n * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.exp(-(x * x + y * y + z * z) / 0.3).astype(np.float32)


def write_config(folder: Path, data: dict | None = None, density: np.ndarray | None = None,
                 name: str = "scene.toml") -> Path:
    """Write ``data`` (default BASE) as ``folder/name`` beside a density.npy (default blob())."""
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / "density.npy", blob() if density is None else density)
    path = folder / name
    path.write_text(toml_dumps(BASE if data is None else data))
    return path


def config_error(path: Path) -> str:
    """The ConfigError message of loading and checking every frame of ``path``."""
    with pytest.raises(ConfigError) as e:
        config = load_config(path)
        config.check(config.frames)
    return str(e.value)


def test_example_config(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # paths resolve against the config's folder, not here
    config = load_config(REPO / "configs" / "grid.toml")
    scene, settings = config.scene(1)
    cam = scene.camera
    np.testing.assert_array_equal(cam.position, [0, 0, -4])
    np.testing.assert_array_equal(cam.look_at, [0, 0, 0])
    np.testing.assert_array_equal(cam.up, [0, 1, 0])
    assert (cam.fov_y, cam.width, cam.height) == (30.0, 500, 424)
    assert settings.method == "zbuffer"
    np.testing.assert_array_equal(scene.background, [0, 0, 0])
    (light,) = scene.lights
    assert isinstance(light, DirectionalLight)
    np.testing.assert_array_equal(light.direction, [0, -1, 0])
    np.testing.assert_array_equal(light.irradiance, [3, 3, 3])
    (vol,) = scene.volumes
    assert vol.channels["density"].shape == (64, 64, 64) and vol.channels["density"].dtype == np.float32
    assert vol.channels["density"].min() >= 0 and vol.channels["density"].max() > 0
    np.testing.assert_array_equal(vol.bbox_min, [-1, -1, -1])
    np.testing.assert_array_equal(vol.bbox_max, [1, 1, 1])
    assert vol.material.sigma_t == 8.0
    np.testing.assert_array_equal(vol.material.albedo, [0.9, 0.9, 0.9])
    assert [(l.type, l.g) for l in vol.material.phase.lobes] == [("hg", 0.3)]
    assert config.output.path == REPO / "configs" / "out" / "grid.####.exr"
    assert config.output.png and config.output.dtype == "half" and not config.output.overwrite
    assert config.frames == range(1, 2) and config.time(1) == 0.0


def test_every_key_reaches_its_dataclass(tmp_path):
    data = copy.deepcopy(BASE)
    data["camera"].update(up=[1.0, 0.0, 0.0], fov_y=45.0)
    data["render"] = {"method": "raytrace", "step": 0.5, "shadow_step": 2.0, "shadow_spacing": 2,
                      "pixels_per_voxel": 0.0,
                      "min_transmittance": 0.01, "composite": "rays", "shading": "voxel",
                      "raytrace_density": "grid", "quality": "high", "tolerance": 0.05, "thick_voxels": True,
                      "background": [0.1, 0.2, 0.3],
                      "multiple_scattering": {"octaves": 3, "a": 0.6, "b": 0.4, "c": 0.3, "d": 0.2}}
    data["output"] = {"path": "frames/x.##.exr", "png": True, "dtype": "float", "overwrite": True,
                      "exposure": -1.5}
    data["animation"] = {"frames": [3, 5], "fps": 12.0}
    data["lights"] += [{"type": "point", "position": [1.0, 2.0, 3.0], "intensity": 5.0},
                       {"type": "ambient", "radiance": [0.1, 0.1, 0.2]}]
    data["volumes"][0].update(
        name="blob", rotation=[0.0, 90.0, 0.0], albedo=0.5, emission=[1.0, 0.5, 0.0], Kd=0.2, Ks=0.3,
        Shi=20.0, blend="add", attenuation={"scale": 2.0, "exponent": 0.5},
        phase={"type": "mix", "lobes": [{"type": "hg", "g": 0.8, "weight": 3.0}, {"type": "rayleigh"}]})
    config = load_config(write_config(tmp_path, data))
    scene, settings = config.scene(4)
    assert settings.as_dict() == {"method": "raytrace", "step": 0.5, "shadow_step": 2.0, "shadow_spacing": 2,
                                  "pixels_per_voxel": 0.0, "min_transmittance": 0.01, "composite": "rays",
                                  "shading": "voxel", "raytrace_density": "grid", "quality": "high",
                                  "tolerance": 0.05, "thick_voxels": True,
                                  "multiple_scattering": {"octaves": 3, "a": 0.6, "b": 0.4, "c": 0.3, "d": 0.2}}
    np.testing.assert_array_equal(scene.background, [0.1, 0.2, 0.3])
    assert scene.camera.fov_y == 45.0 and (scene.camera.width, scene.camera.height) == (16, 12)
    np.testing.assert_array_equal(scene.camera.up, [1, 0, 0])
    _, point, ambient = scene.lights
    assert isinstance(point, PointLight) and isinstance(ambient, AmbientLight)
    np.testing.assert_array_equal(point.position, [1, 2, 3])
    np.testing.assert_array_equal(point.intensity, [5, 5, 5])
    np.testing.assert_array_equal(ambient.radiance, [0.1, 0.1, 0.2])
    vol = scene.volumes[0]
    m = vol.material
    assert vol.name == "blob"
    np.testing.assert_allclose(vol.rotation, [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_array_equal(m.albedo, [0.5, 0.5, 0.5])
    np.testing.assert_array_equal(m.emission.radiance, [1.0, 0.5, 0.0])
    assert (m.Kd, m.Ks, m.Shi, m.blend) == (0.2, 0.3, 20.0, "add")
    assert (m.attenuation.scale, m.attenuation.exponent) == (2.0, 0.5)
    assert [(l.type, l.g) for l in m.phase.lobes] == [("hg", 0.8), ("rayleigh", 0.0)]
    np.testing.assert_allclose(m.phase.weights, [0.75, 0.25])
    np.testing.assert_array_equal(vol.channels["density"], blob())
    out = config.output
    assert out.path == tmp_path / "frames" / "x.##.exr"
    assert (out.png, out.dtype, out.overwrite, out.exposure) == (True, "float", True, -1.5)
    assert out.paths(4) == [tmp_path / "frames" / "x.04.exr", tmp_path / "frames" / "x.04.png"]
    assert config.frames == range(3, 6)
    assert config.time(3) == 0.0 and config.time(5) == pytest.approx(2 / 12)


def test_defaults(tmp_path):
    config = load_config(write_config(tmp_path))
    scene, settings = config.scene(1)
    assert settings.method == "zbuffer" and scene.volumes[0].name == "grid1"
    assert config.output.path == tmp_path / "out" / "frame.####.exr"
    assert (config.output.png, config.output.dtype, config.output.overwrite, config.output.exposure) == \
        (False, "half", False, 0.0)
    assert config.output.frame_path(7).name == "frame.0007.exr"
    assert config.output.frame_path(12345).name == "frame.12345.exr"  # wider numbers are not cut


def test_relative_paths_resolve_against_the_config_folder(tmp_path, monkeypatch):
    folder = tmp_path / "scenes"
    data = copy.deepcopy(BASE)
    data["volumes"][0]["file"] = "grids/d.npy"
    data["output"] = {"path": "renders/f.####.exr"}
    write_config(folder, data)
    (folder / "grids").mkdir()
    np.save(folder / "grids" / "d.npy", 2 * blob())
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    config = load_config(Path("..") / "scenes" / "scene.toml")  # a relative config path too
    np.testing.assert_array_equal(config.scene(1)[0].volumes[0].channels["density"], 2 * blob())
    assert config.output.frame_path(1).resolve() == folder / "renders" / "f.0001.exr"


def test_absolute_input_path(tmp_path):
    np.save(tmp_path / "abs.npy", 3 * blob())
    data = copy.deepcopy(BASE)
    data["volumes"][0]["file"] = str(tmp_path / "abs.npy")
    config = load_config(write_config(tmp_path / "cfg", data))
    np.testing.assert_array_equal(config.scene(1)[0].volumes[0].channels["density"], 3 * blob())


def test_npz_key(tmp_path):
    np.savez(tmp_path / "grids.npz", a=blob(), b=4 * blob())
    np.savez(tmp_path / "one.npz", only=5 * blob())
    data = copy.deepcopy(BASE)
    data["volumes"][0]["file"] = "grids.npz"
    data["volumes"][0]["key"] = "b"
    data["volumes"].append({**BASE["volumes"][0], "file": "one.npz"})
    scene, _ = load_config(write_config(tmp_path, data)).scene(1)
    np.testing.assert_array_equal(scene.volumes[0].channels["density"], 4 * blob())
    np.testing.assert_array_equal(scene.volumes[1].channels["density"], 5 * blob())


def test_out_override_resolves_against_the_working_directory(tmp_path, monkeypatch):
    config = load_config(write_config(tmp_path / "cfg"))
    monkeypatch.chdir(tmp_path)
    out = config.with_overrides(out="renders/a.###.exr").output
    assert out.frame_path(2) == tmp_path / "renders" / "a.002.exr"
    assert config.output.path == tmp_path / "cfg" / "out" / "frame.####.exr"  # the original is unchanged
    with pytest.raises(ConfigError, match=r"--out 'a\.exr'.*'#'"):
        config.with_overrides(out="a.exr")


def test_method_and_overwrite_overrides(tmp_path):
    config = load_config(write_config(tmp_path))
    new = config.with_overrides(method="raytrace", overwrite=True)
    assert new.scene(1)[1].method == "raytrace" and new.output.overwrite
    assert config.scene(1)[1].method == "zbuffer" and not config.output.overwrite


@pytest.mark.parametrize("spec, frames", [
    ("1-48", range(1, 49)), ("7", range(7, 8)), (" 2 - 4 ", range(2, 5)), ([3, 5], range(3, 6)),
    ("0-0", range(0, 1)),
])
def test_parse_frames(spec, frames):
    assert parse_frames(spec) == frames


@pytest.mark.parametrize("spec", ["5-3", "a", "1-", "-1-3", "1.5-3", [1], [1.0, 2.0], [True, 2], 7, [4, 2]])
def test_parse_frames_rejects(spec):
    with pytest.raises(ValueError, match="must"):
        parse_frames(spec)


def test_animation_frames_and_time(tmp_path):
    data = {**BASE, "animation": {"frames": "10-20"}}
    config = load_config(write_config(tmp_path, data))
    assert config.frames == range(10, 21) and config.fps == 24.0
    assert config.time(16) == pytest.approx(0.25)
    assert config.select_frames(None) == range(10, 21)
    assert config.select_frames("12-14") == range(12, 15)
    msg = str(pytest.raises(ConfigError, config.select_frames, "5-12").value)
    assert "--frames 5-12" in msg and "10-20" in msg and "scene.toml" in msg
    msg = str(pytest.raises(ConfigError, config.scene, 21).value)
    assert "frame 21" in msg and "scene.toml" in msg


def test_still_is_frame_1(tmp_path):
    config = load_config(write_config(tmp_path))
    assert config.select_frames("1") == range(1, 2)
    for spec in ("2", "1-2", "0"):
        msg = str(pytest.raises(ConfigError, config.select_frames, spec).value)
        assert f"--frames {spec}" in msg and "still" in msg and "scene.toml" in msg


def _set(table_path, value):
    """A BASE edit: set ``value`` at ``table_path`` (a tuple of keys and indices; value
    None deletes)."""
    def edit(data):
        *head, last = table_path
        target = data
        for k in head:
            target = target[k]
        if value is None:
            del target[last]
        else:
            target[last] = value
    return edit


# (edit of BASE, what the message must contain besides the file name)
ERRORS = {
    "unknown top-level key": (_set(("colour",), 1), ["'colour'", "unknown key"]),
    "unknown camera key": (_set(("camera", "fov"), 30.0), ["[camera] 'fov'", "did you mean 'fov_y'"]),
    "unknown volume key": (_set(("volumes", 0, "sigma"), 1.0), ["[[volumes]] #1 'sigma'", "sigma_t"]),
    "unknown light key": (_set(("lights", 0, "color"), 1.0), ["[[lights]] #1 'color'", "unknown key"]),
    "unknown render key": (_set(("render",), {"methd": "raytrace"}), ["[render] 'methd'"]),
    "unknown output key": (_set(("output",), {"file": "a.#.exr"}), ["[output] 'file'"]),
    "unknown animation key": (_set(("animation",), {"frames": "1-2", "rate": 3}), ["[animation] 'rate'"]),
    "unknown phase key": (_set(("volumes", 0, "phase"), {"type": "hg", "gg": 0.3}), ["'phase'", "'gg'"]),
    "unknown lobe key": (_set(("volumes", 0, "phase"), {"type": "mix", "lobes": [{"type": "hg", "gee": 0.3}]}),
                         ["'phase'", "'gee'"]),
    "unknown attenuation key": (_set(("volumes", 0, "attenuation"), {"scale": 1.0, "exponant": 2.0}),
                                ["'attenuation.exponant'", "did you mean 'exponent'"]),
    "width not an integer": (_set(("camera", "width"), 16.5), ["[camera] 'width'", "an integer"]),
    "fov_y a string": (_set(("camera", "fov_y"), "wide"), ["[camera] 'fov_y'", "a finite number"]),
    "position of 2 numbers": (_set(("camera", "position"), [0.0, 1.0]), ["[camera] 'position'", "3 finite"]),
    "sigma_t a string": (_set(("volumes", 0, "sigma_t"), "x"), ["'sigma_t'", "a finite number"]),
    "sigma_t NaN": (_set(("volumes", 0, "sigma_t"), math.nan), ["'sigma_t'", "finite", "nan"]),
    "albedo with a string": (_set(("volumes", 0, "albedo"), [1.0, "a", 0.0]), ["'albedo'"]),
    "png not a bool": (_set(("output",), {"png": 1}), ["[output] 'png'", "true or false"]),
    "phase g a string": (_set(("volumes", 0, "phase"), {"type": "hg", "g": "x"}), ["'phase.g'"]),
    "phase a number": (_set(("volumes", 0, "phase"), 0.3), ["'phase'", "phase type name"]),
    "lobes not tables": (_set(("volumes", 0, "phase"), {"type": "mix", "lobes": ["hg"]}), ["'phase.lobes'"]),
    "attenuation not a table": (_set(("volumes", 0, "attenuation"), 2.0), ["'attenuation'", "a table"]),
    "lights a table": (_set(("lights",), {"type": "ambient"}), ["'lights'", "[[lights]]"]),
    "camera a value": (_set(("camera",), 3), ["'camera'", "[camera]"]),
    "sigma_t negative": (_set(("volumes", 0, "sigma_t"), -1.0),
                         ["[[volumes]] #1 'sigma_t': must be a finite number >= 0, got -1.0"]),
    "albedo above 1": (_set(("volumes", 0, "albedo"), 1.5), ["[[volumes]] #1 'albedo'", "[0, 1]"]),
    "phase g out of range": (_set(("volumes", 0, "phase"), {"type": "hg", "g": 1.5}), ["'phase'", "1.5"]),
    "rayleigh with g": (_set(("volumes", 0, "phase"), {"type": "rayleigh", "g": 0.5}), ["'phase'", "'g'"]),
    "bad blend": (_set(("volumes", 0, "blend"), "screen"), ["'blend'", "screen"]),
    "attenuation exponent 0": (_set(("volumes", 0, "attenuation"), {"exponent": 0.0}),
                               ["'attenuation.exponent'", "> 0"]),
    "missing file": (_set(("volumes", 0, "file"), "nothere.npy"), ["[[volumes]] #1 'file'", "nothere.npy",
                                                                 "no such file"]),
    "not a numpy file": (_set(("volumes", 0, "file"), "scene.toml"), ["'file'", ".npy or .npz"]),
    "key for npy": (_set(("volumes", 0, "key"), "a"), ["'key'", "density.npy"]),
    "zero-size box": (_set(("volumes", 0, "bbox_max"), [1.0, -1.0, 1.0]), ["[[volumes]] #1", "bbox_min",
                                                                         "bbox_max", "zero or negative"]),
    "look_at == position": (_set(("camera", "look_at"), [0.0, 0.0, -4.0]), ["[camera] 'look_at'", "position"]),
    "up along the view": (_set(("camera", "up"), [0.0, 0.0, 1.0]), ["[camera] 'up'", "parallel"]),
    "fov_y 180": (_set(("camera", "fov_y"), 180.0), ["[camera] 'fov_y'"]),
    "unknown volume type": (_set(("volumes", 0, "type"), "smoke"), ["[[volumes]] #1 'type'", "'smoke'", "grid"]),
    "unknown light type": (_set(("lights", 0, "type"), "spot"), ["[[lights]] #1 'type'", "'spot'", "directional"]),
    "bad method": (_set(("render",), {"method": "path"}), ["[render] 'method'", "zbuffer", "'path'"]),
    "bad shading": (_set(("render",), {"shading": "pixel"}), ["[render] 'shading'", "voxel", "'pixel'"]),
    "bad raytrace_density": (_set(("render",), {"raytrace_density": "particles"}),
                             ["[render] 'raytrace_density'", "exact", "'particles'"]),
    "bad step": (_set(("render",), {"step": 0.0}), ["[render] 'step'"]),
    "bad shadow_spacing": (_set(("render",), {"shadow_spacing": 3}), ["[render] 'shadow_spacing'", "[1, 2]", "3"]),
    "unknown multiple_scattering key": (_set(("render",), {"multiple_scattering": {"octave": 3}}),
                                        ["[render] 'multiple_scattering.octave'", "did you mean 'octaves'"]),
    "multiple_scattering a above 1": (_set(("render",), {"multiple_scattering": {"octaves": 3, "a": 1.5}}),
                                      ["[render] 'multiple_scattering.a'", "[0, 1]", "1.5"]),
    "multiple_scattering octaves 0": (_set(("render",), {"multiple_scattering": {"octaves": 0}}),
                                      ["[render] 'multiple_scattering.octaves'", "1 to 8"]),
    "multiple_scattering not a table": (_set(("render",), {"multiple_scattering": 3}),
                                        ["[render] 'multiple_scattering'", "true, false or a table"]),
    "multiple_scattering d negative": (_set(("render",), {"multiple_scattering": {"octaves": 3, "d": -1.0}}),
                                       ["[render] 'multiple_scattering.d'", "world length >= 0"]),
    "shadow_spacing not an integer": (_set(("render",), {"shadow_spacing": 1.5}),
                                      ["[render] 'shadow_spacing'", "an integer"]),
    "negative background": (_set(("render",), {"background": -1.0}), ["[render] 'background'"]),
    "zero light direction": (_set(("lights", 0, "direction"), [0.0, 0.0, 0.0]), ["[[lights]] #1 'direction'"]),
    "missing position": (_set(("camera", "position"), None), ["[camera] 'position'", "missing"]),
    "missing bbox_min": (_set(("volumes", 0, "bbox_min"), None), ["[[volumes]] #1 'bbox_min'", "missing"]),
    "missing file key": (_set(("volumes", 0, "file"), None), ["[[volumes]] #1 'file'", "missing"]),
    "missing volume type": (_set(("volumes", 0, "type"), None), ["[[volumes]] #1 'type'", "missing"]),
    "missing light type": (_set(("lights", 0, "type"), None), ["[[lights]] #1 'type'", "missing"]),
    "missing direction": (_set(("lights", 0, "direction"), None), ["[[lights]] #1 'direction'", "missing"]),
    "missing camera": (_set(("camera",), None), ["[camera]", "missing table"]),
    "missing frames": (_set(("animation",), {"fps": 24.0}), ["[animation] 'frames'", "missing"]),
    "bad frames": (_set(("animation",), {"frames": "5-1"}), ["[animation] 'frames'", "5-1"]),
    "zero fps": (_set(("animation",), {"frames": "1-2", "fps": 0.0}), ["[animation] 'fps'", "> 0"]),
    "pattern without #": (_set(("output",), {"path": "out/a.exr"}), ["[output] 'path'", "'#'"]),
    "pattern with two runs": (_set(("output",), {"path": "out/##/a.##.exr"}), ["[output] 'path'", "one run"]),
    "pattern not exr": (_set(("output",), {"path": "out/a.####.png"}), ["[output] 'path'", ".exr"]),
    "bad dtype": (_set(("output",), {"dtype": "double"}), ["[output] 'dtype'", "half"]),
    "exposure NaN": (_set(("output",), {"exposure": math.nan}), ["[output] 'exposure'"]),
}


@pytest.mark.parametrize("case", sorted(ERRORS))
def test_config_errors(tmp_path, case):
    edit, fragments = ERRORS[case]
    data = copy.deepcopy(BASE)
    edit(data)
    msg = config_error(write_config(tmp_path, data))
    assert msg.startswith(f"{tmp_path / 'scene.toml'}: ")
    assert "\n" not in msg  # one clear line
    for fragment in fragments:
        assert fragment in msg


@pytest.mark.parametrize("density, fragments", [
    (-blob(), ["'file'", "density.npy", ">= 0"]),
    (np.where(blob() > 0.5, np.nan, blob()).astype(np.float32), ["'file'", "density.npy", "NaN"]),
    (np.ones((4, 4), np.float32), ["'file'", "density.npy", "3D", "(4, 4)"]),
    (np.ones((2, 2, 2), bool), ["'file'", "density.npy", "dtype bool"]),
])
def test_bad_density_files(tmp_path, density, fragments):
    msg = config_error(write_config(tmp_path, density=density))
    assert "scene.toml: [[volumes]] #1 'file': " in msg
    for fragment in fragments:
        assert fragment in msg


def test_npz_key_errors(tmp_path):
    np.savez(tmp_path / "two.npz", a=blob(), b=blob())
    data = copy.deepcopy(BASE)
    data["volumes"][0]["file"] = "two.npz"
    msg = config_error(write_config(tmp_path, data))
    assert "'key'" in msg and "two.npz" in msg and "2 arrays" in msg
    data["volumes"][0]["key"] = "c"
    msg = config_error(write_config(tmp_path, data))
    assert "[[volumes]] #1 'key': 'c' is not in two.npz" in msg


def test_unreadable_and_invalid_config_files(tmp_path):
    msg = str(pytest.raises(ConfigError, load_config, tmp_path / "none.toml").value)
    assert "none.toml" in msg and "no such config file" in msg
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera\nposition = 1\n")
    msg = str(pytest.raises(ConfigError, load_config, bad).value)
    assert "bad.toml" in msg and "invalid TOML" in msg


def test_errors_name_the_failing_volume_and_light(tmp_path):
    data = copy.deepcopy(BASE)
    data["volumes"].append({**BASE["volumes"][0], "sigma_t": -2.0})
    data["lights"].append({"type": "point", "position": [0.0, 0.0, 0.0], "intensity": -1.0})
    msg = config_error(write_config(tmp_path, data))
    assert "[[lights]] #2 'intensity'" in msg  # lights are checked before volumes
    del data["lights"][1]
    msg = config_error(write_config(tmp_path, data))
    assert "[[volumes]] #2 'sigma_t'" in msg


@pytest.fixture
def temporary_types():
    """Volume types a test registers are removed after it."""
    before = set(VOLUME_TYPES)
    yield
    for name in set(VOLUME_TYPES) - before:
        del VOLUME_TYPES[name]


def test_registering_a_volume_type(tmp_path, temporary_types):
    calls = []

    @volume_type("test_pulse", keys={"peak": "number", "n": "integer"}, required=("peak",))
    def pulse(table, frame, time, config_dir, box):
        calls.append((table, frame, time, config_dir, tuple(map(tuple, box))))
        if frame == 13:
            raise ValueError(f"'peak' cannot pulse at frame {frame}")
        return np.full((table.get("n", 2),) * 3, table["peak"] * (1 + time), np.float32)

    data = copy.deepcopy(BASE)
    data["animation"] = {"frames": "10-13", "fps": 2.0}
    data["volumes"] = [{"type": "test_pulse", "peak": 2.0, "n": 3, "bbox_min": [0.0, 0.0, 0.0],
                        "bbox_max": [1.0, 1.0, 1.0], "sigma_t": 4.0}]
    path = write_config(tmp_path, data)
    # Loading builds every frame, so a failure at the last frame shows before any render.
    msg = config_error(path)
    assert "scene.toml: [[volumes]] #1 'peak': cannot pulse at frame 13" in msg
    assert [c[1] for c in calls] == [10, 11, 12, 13]
    # The builder sees only its own keys, the frame, its time in seconds, the config folder
    # and the box.
    assert calls[1] == ({"peak": 2.0, "n": 3}, 11, 0.5, tmp_path, ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))
    data["animation"]["frames"] = "10-12"
    scene, _ = load_config(write_config(tmp_path, data)).scene(11)
    np.testing.assert_array_equal(scene.volumes[0].channels["density"], np.full((3, 3, 3), 3.0, np.float32))
    assert scene.volumes[0].material.sigma_t == 4.0 and scene.volumes[0].name == "test_pulse1"
    # Its keys are checked like every other.
    data["volumes"][0]["n"] = 2.5
    assert "[[volumes]] #1 'n': must be an integer" in config_error(write_config(tmp_path, data))
    del data["volumes"][0]["peak"]
    del data["volumes"][0]["n"]
    assert "[[volumes]] #1 'peak': missing" in config_error(write_config(tmp_path, data))


def test_volume_type_registration_errors(temporary_types):
    def build(table, frame, time, config_dir, box):
        return np.ones((1, 1, 1), np.float32)

    with pytest.raises(ValueError, match="already registered"):
        volume_type("grid", keys={})(build)
    with pytest.raises(ValueError, match="sigma_t"):
        volume_type("test_clash", keys={"sigma_t": "number"})
    with pytest.raises(ValueError, match="seed"):
        volume_type("test_required", keys={}, required=("seed",))


def test_registered_types_use_known_kinds():
    assert "grid" in VOLUME_TYPES
    for vtype in VOLUME_TYPES.values():
        assert set(vtype.keys.values()) <= set(KINDS), vtype.name


def test_scene_is_a_pure_function_of_the_frame(tmp_path):
    config = load_config(write_config(tmp_path))
    a, b = config.scene(1)[0], config.scene(1)[0]
    assert a is not b and a.camera is not b.camera
    np.testing.assert_array_equal(a.volumes[0].channels["density"], b.volumes[0].channels["density"])
    a.volumes[0].channels["density"][...] = 0  # one frame's scene cannot change the next
    assert config.scene(1)[0].volumes[0].channels["density"].max() == 1.0


def test_config_pickles(tmp_path):
    """Dask workers get the Config by pickle and build their frames from it."""
    config = load_config(write_config(tmp_path, {**BASE, "animation": {"frames": "1-3"}}))
    copy_ = pickle.loads(pickle.dumps(config))
    assert copy_ == config
    np.testing.assert_array_equal(copy_.scene(3)[0].volumes[0].channels["density"], config.scene(3)[0].volumes[0].channels["density"])


CONFIGS = sorted((Path(__file__).parent.parent / "configs").glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_example_configs_load_and_check(path):
    # every example scene runs as it is: its inputs exist and every frame builds
    config = load_config(path)
    config.check(config.frames)
    scene, settings = config.scene(config.frames[0])
    # lights wherever a volume scatters (a bolt alone is its own light)
    assert scene.volumes and (scene.lights or all(v.material.sigma_t == 0 for v in scene.volumes))
