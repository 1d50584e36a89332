"""EXR and PNG export: round trips through OpenImageIO, metadata, atomic and safe writes."""
import os

import colour
import numpy as np
import OpenImageIO as oiio
import pytest

import skyfire
from skyfire.pipelines import export, exr
from skyfire.pipelines.export import (OutputSettings, check_outputs, frame_metadata, srgb_preview,
                                      write_exr, write_png)
from skyfire.render import Camera, RenderSettings, Scene

from .tolerances import HALF_FLOAT_ATOL, HALF_FLOAT_RTOL


def premultiplied_rgba(h: int = 5, w: int = 7, seed: int = 0) -> np.ndarray:
    """(h, w, 4) float32 premultiplied RGBA: rgb <= alpha over a range of magnitudes, plus
    pixels that unpremultiplying would change: transparent, opaque and purely additive
    (alpha 0, rgb > 0, as self-luminous media give)."""
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0, 1, (h, w, 1))
    rgba = np.concatenate([alpha * rng.uniform(0, 1, (h, w, 3)) * 10.0 ** rng.uniform(-6, 2, (h, w, 1)), alpha], -1)
    rgba[0, 0] = [0, 0, 0, 0]
    rgba[0, 1] = [0.25, 0.5, 0.125, 0.5]
    rgba[0, 2] = [0.75, 0.25, 0.125, 1.0]
    rgba[0, 3] = [3.0, 1.5, 0.25, 0.0]
    return rgba.astype(np.float32)


def read(path):
    """(pixels as float32 (H, W, C), ImageSpec) of an image file."""
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    pixels = inp.read_image("float")
    inp.close()
    return pixels, spec


def test_exr_half_round_trip(tmp_path):
    rgba = premultiplied_rgba()
    path = write_exr(tmp_path / "f.exr", rgba)
    back, spec = read(path)
    assert spec.format == oiio.TypeDesc("half")
    assert tuple(spec.channelnames) == ("R", "G", "B", "A") and spec.alpha_channel == 3
    assert back.shape == rgba.shape
    np.testing.assert_allclose(back, rgba, rtol=HALF_FLOAT_RTOL, atol=HALF_FLOAT_ATOL)
    # Premultiplied values (exact in half) come back as written, additive (alpha 0) pixels included.
    np.testing.assert_array_equal(back[0, :4], rgba[0, :4])


def test_exr_float_is_exact(tmp_path):
    rgba = premultiplied_rgba(seed=1)
    back, spec = read(write_exr(tmp_path / "f.exr", rgba, dtype="float"))
    assert spec.format == oiio.TypeDesc("float")
    np.testing.assert_array_equal(back, rgba)


def test_exr_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="dtype"):
        write_exr(tmp_path / "f.exr", premultiplied_rgba(), dtype="double")
    with pytest.raises(ValueError, match=r"\(height, width, 4\)"):
        write_exr(tmp_path / "f.exr", np.zeros((4, 4, 3), np.float32))
    assert not list(tmp_path.iterdir())


def test_exr_metadata(tmp_path):
    camera = Camera(position=[0, 1, -4], look_at=[0, 0, 0], fov_y=40.0, width=7, height=5)
    settings = RenderSettings(method="raytrace", step=0.5, multiple_scattering={"octaves": 3, "a": 0.5})
    md = frame_metadata(frame=12, time=0.5, scene=Scene(camera), settings=settings,
                        device="PoCL / cpu", seconds=1.25, timings={"sweep": 0.75},
                        ways={"composite": "slices", "shading": "ray"})
    _, spec = read(write_exr(tmp_path / "f.exr", premultiplied_rgba(), metadata=md))
    get = spec.getattribute
    assert get("skyfire:version") == skyfire.__version__
    assert get("skyfire:frame") == 12 and get("skyfire:time") == 0.5
    assert get("skyfire:method") == "raytrace" and get("skyfire:step") == 0.5
    flat = {}
    for name, value in settings.as_dict().items():  # a table's keys one attribute each
        flat.update({f"{name}:{k}": v for k, v in value.items()} if isinstance(value, dict) else {name: value})
    assert flat["multiple_scattering:octaves"] == 3 and flat["multiple_scattering:a"] == 0.5
    for name, value in flat.items():
        assert get(f"skyfire:{name}") == (value if isinstance(value, (str, bool)) else pytest.approx(value))
    assert get("skyfire:camera:position") == pytest.approx((0, 1, -4))
    assert get("skyfire:camera:look_at") == pytest.approx((0, 0, 0))
    assert get("skyfire:camera:up") == pytest.approx((0, 1, 0))
    assert get("skyfire:camera:fov_y") == 40.0
    assert (get("skyfire:camera:width"), get("skyfire:camera:height")) == (7, 5)
    assert get("skyfire:device") == "PoCL / cpu"
    assert get("skyfire:render_seconds") == 1.25 and get("skyfire:timing:sweep") == 0.75
    assert get("skyfire:used:composite") == "slices" and get("skyfire:used:shading") == "ray"


def test_write_creates_folders_and_leaves_no_temporary_files(tmp_path):
    path = write_exr(tmp_path / "a" / "b" / "f.0001.exr", premultiplied_rgba())
    write_png(tmp_path / "a" / "b" / "f.0001.png", premultiplied_rgba())
    assert sorted(p.name for p in path.parent.iterdir()) == ["f.0001.exr", "f.0001.png"]


def test_failed_write_leaves_no_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    path = write_exr(tmp_path / "f.exr", premultiplied_rgba(seed=2))
    before = path.read_bytes()

    def half_write(filename, *args):
        with open(filename, "wb") as f:
            f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(export, "_oiio_write", half_write)  # OpenImageIO's codecs
    monkeypatch.setattr(exr, "write", half_write)  # pipelines/exr.py's
    for compression in ("zip", "none", "piz"):
        with pytest.raises(OSError, match="disk full"):
            write_exr(path, premultiplied_rgba(seed=3), overwrite=True, compression=compression)
        with pytest.raises(OSError, match="disk full"):
            write_exr(tmp_path / "new.exr", premultiplied_rgba(), compression=compression)
    assert [p.name for p in tmp_path.iterdir()] == ["f.exr"]
    assert path.read_bytes() == before


def test_refuses_to_overwrite(tmp_path):
    first = premultiplied_rgba(seed=4)
    path = write_exr(tmp_path / "f.exr", first, dtype="float")
    with pytest.raises(FileExistsError, match="f.exr"):
        write_exr(path, premultiplied_rgba(seed=5))
    with pytest.raises(FileExistsError, match="f.exr"):
        write_png(path, premultiplied_rgba(seed=5))
    np.testing.assert_array_equal(read(path)[0], first)
    second = premultiplied_rgba(seed=6)
    write_exr(path, second, dtype="float", overwrite=True)
    np.testing.assert_array_equal(read(path)[0], second)
    assert [p.name for p in tmp_path.iterdir()] == ["f.exr"]


def test_check_outputs_names_the_first_existing_file(tmp_path):
    paths = [tmp_path / f"f.{i}.exr" for i in range(4)]
    paths[2].touch()
    paths[3].touch()
    check_outputs(paths[:2])
    check_outputs(paths, overwrite=True)
    with pytest.raises(FileExistsError) as e:
        check_outputs(paths)
    assert str(paths[2]) in str(e.value) and "2 of 4" in str(e.value)


def test_srgb_preview_known_values():
    linear = np.array([0.0, 0.0031308, 0.18, 0.5, 1.0, 2.0, -0.1], np.float32)
    rgba = np.zeros((1, linear.size, 4), np.float32)
    rgba[0, :, :3] = linear[:, None]
    rgba[0, :, 3] = 0.3  # alpha is dropped, never divided out
    png = srgb_preview(rgba)
    assert png.shape == (1, linear.size, 3) and png.dtype == np.uint8
    # IEC 61966-2-1: 12.92 x below 0.0031308, else 1.055 x^(1/2.4) - 0.055; times 255, rounded.
    np.testing.assert_array_equal(png[0, :, 0], [0, 10, 118, 188, 255, 255, 0])
    # +1 stop doubles the linear value before encoding.
    rgba[0, :, :3] = 0.25
    assert (srgb_preview(rgba, exposure=1.0) == 188).all()
    assert (srgb_preview(rgba, exposure=-1.0) == srgb_preview(rgba / 2)).all()


def test_srgb_preview_matches_colour_science():
    # random values, and a dense ramp over the dark end where the codes are closest
    rgba = np.random.default_rng(7).uniform(-0.1, 2.2, (60, 50, 4)).astype(np.float32)
    rgba[0, :, 0] = np.linspace(0, 0.02, 50)
    ramp = np.zeros((1, 200_001, 4), np.float32)
    ramp[0, :, :3] = np.linspace(0, 1, 200_001)[:, None]
    for image, exposure in ((rgba, -1.0), (rgba, 0.3), (ramp, 0.0)):
        linear = np.clip(image[..., :3].astype(np.float64) * 2.0 ** exposure, 0, 1)
        expected = np.round(colour.cctf_encoding(linear, function="sRGB") * 255)
        np.testing.assert_array_equal(srgb_preview(image, exposure=exposure), expected)


@pytest.mark.parametrize("deflate", list(exr.DEFLATERS))
@pytest.mark.parametrize("h, w", [(5, 7), (1, 1), (1001, 3)])
def test_png_file(tmp_path, monkeypatch, deflate, h, w):
    """The PNG read back by OpenImageIO (libpng) and by Pillow: the preview's codes."""
    monkeypatch.setattr(exr, "DEFLATE", deflate)
    rgba = np.random.default_rng(8).uniform(-0.1, 1.5, (h, w, 4)).astype(np.float32)
    path = write_png(tmp_path / "f.png", rgba, exposure=0.5)
    pixels, spec = read(path)
    assert spec.nchannels == 3 and spec.format == oiio.TypeDesc("uint8")
    np.testing.assert_array_equal(np.round(pixels * 255), srgb_preview(rgba, exposure=0.5))
    image = pytest.importorskip("PIL.Image").open(path)
    assert image.mode == "RGB"
    np.testing.assert_array_equal(np.asarray(image), srgb_preview(rgba, exposure=0.5))


def test_output_settings(tmp_path):
    out = OutputSettings(path=tmp_path / "r" / "cloud.####.exr", png=True, dtype="float", exposure=1.0)
    assert out.frame_path(7) == tmp_path / "r" / "cloud.0007.exr"
    assert out.paths(7) == [tmp_path / "r" / "cloud.0007.exr", tmp_path / "r" / "cloud.0007.png"]
    rgba = premultiplied_rgba(seed=9)
    written, overflow = out.write(7, rgba, {"skyfire:frame": 7})
    assert written == out.paths(7) and overflow is None
    back, spec = read(written[0])
    np.testing.assert_array_equal(back, rgba)
    assert spec.getattribute("skyfire:frame") == 7
    np.testing.assert_array_equal(np.round(read(written[1])[0] * 255), srgb_preview(rgba, 1.0))
    with pytest.raises(FileExistsError):
        out.write(7, rgba)
    assert OutputSettings(path=tmp_path / "x.#.exr").paths(3) == [tmp_path / "x.3.exr"]
    for bad in ("x.exr", "x.#.#.exr", "x.#.tif"):
        with pytest.raises(ValueError, match="'path'"):
            OutputSettings(path=bad)
    assert sorted(os.listdir(tmp_path / "r")) == ["cloud.0007.exr", "cloud.0007.png"]


# -- patterns, AOV layers, standard header attributes, half overflow, movie ----------------

@pytest.mark.parametrize("pattern, name", [("f.####.exr", "f.0007.exr"), ("f.%04d.exr", "f.0007.exr"),
                                           ("f.$F4.exr", "f.0007.exr"), ("f.%d.exr", "f.7.exr"),
                                           ("f_$F.exr", "f_7.exr"), ("f.##.exr", "f.07.exr")])
def test_frame_patterns(tmp_path, pattern, name):
    out = OutputSettings(path=tmp_path / pattern)
    assert out.frame_path(7) == tmp_path / name
    assert out.frame_path(12345).name == name.replace("0007", "12345").replace("07", "12345").replace("7", "12345")
    assert out.movie_path() == tmp_path / (pattern.split(".")[0].split("_")[0] + ".mp4")


@pytest.mark.parametrize("pattern", ["f.exr", "f.####.%04d.exr", "f.$F4.$F.exr"])
def test_frame_pattern_needs_one_token(pattern):
    with pytest.raises(ValueError, match="exactly one run of '#'"):
        OutputSettings(path=pattern)


def frame_with_aovs(h=5, w=7, background=(0.2, 0.3, 0.5), seed=0):
    """rgba and aovs that satisfy the Frame's identity rgb = scatter + emission +
    background * transmittance (depth +inf where the opacity never passes 0.5)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, (h, w, 1)).astype(np.float32)
    aovs = {"emission": rng.uniform(0, 2, (h, w, 3)).astype(np.float32),
            "scatter": rng.uniform(0, 1, (h, w, 3)).astype(np.float32), "transmittance": t,
            "depth": np.where(t < 0.5, rng.uniform(1, 1000, (h, w, 1)), np.inf).astype(np.float32)}
    rgb = aovs["scatter"] + aovs["emission"] + np.asarray(background, np.float32) * t
    return np.concatenate([rgb, 1 - t], -1), aovs


def test_aov_layers_are_named_as_compositors_expect(tmp_path):
    rgba, aovs = frame_with_aovs()
    out = OutputSettings(path=tmp_path / "f.####.exr", aovs=["emission", "scatter", "transmittance", "depth"])
    (path,), overflow = out.write(3, rgba, aovs=aovs)
    pixels, spec = read(path)
    names = list(spec.channelnames)
    assert names[:4] == ["R", "G", "B", "A"] and sorted(names[4:]) == sorted(
        ["emission.R", "emission.G", "emission.B", "scatter.R", "scatter.G", "scatter.B", "transmittance.Y",
         "depth.Z"])
    layer = {n: pixels[..., i] for i, n in enumerate(names)}
    assert spec.channelformat(names.index("depth.Z")) == oiio.TypeDesc("float")
    assert spec.channelformat(names.index("emission.R")) == oiio.TypeDesc("half")
    np.testing.assert_array_equal(layer["depth.Z"], aovs["depth"][..., 0])  # float, +inf kept
    for name, channels in (("emission", "RGB"), ("scatter", "RGB"), ("transmittance", "Y")):
        for i, c in enumerate(channels):
            np.testing.assert_allclose(layer[f"{name}.{c}"], aovs[name][..., i], rtol=HALF_FLOAT_RTOL,
                                       atol=HALF_FLOAT_ATOL)
    # the beauty read back equals its layers' sum within the half rounding of each
    beauty = np.stack([layer[c] for c in "RGB"], -1)
    parts = sum(np.stack([layer[f"{n}.{c}"] for c in "RGB"], -1) for n in ("scatter", "emission"))
    np.testing.assert_allclose(beauty, parts + np.array([0.2, 0.3, 0.5]) * layer["transmittance.Y"][..., None],
                               rtol=4 * HALF_FLOAT_RTOL, atol=4 * HALF_FLOAT_ATOL)
    only = OutputSettings(path=tmp_path / "g.####.exr", aovs=["depth"])
    assert list(read(only.write(3, rgba, aovs=aovs).paths[0])[1].channelnames) == ["R", "G", "B", "A", "depth.Z"]


def test_a_missing_aov_is_an_error_not_zeros(tmp_path):
    rgba, aovs = frame_with_aovs()
    out = OutputSettings(path=tmp_path / "f.####.exr", aovs=["emission", "depth"])
    with pytest.raises(export.MissingAOVError, match=r"\['depth'\].*has \['emission'\]"):
        out.write(1, rgba, aovs={"emission": aovs["emission"]})
    with pytest.raises(ValueError, match="'aovs'"):
        OutputSettings(aovs=["normals"])
    assert not list(tmp_path.iterdir())


def test_standard_header_attributes_rebuild_the_camera(tmp_path):
    camera = Camera(position=[1, 2, -4], look_at=[0.2, 0.1, 0.3], up=[0.1, 1, 0], fov_y=35.0, width=9, height=5)
    md = frame_metadata(frame=1, time=0.0, scene=Scene(camera), settings=RenderSettings(), device="d", seconds=0.1,
                        fps=24.0, config_hash="abc", config="/x/shot.toml")
    path = write_exr(tmp_path / "f.exr", premultiplied_rgba(5, 9), metadata=md)
    _, spec = read(path)
    assert spec.getattribute("skyfire:fps") == 24.0 and spec.getattribute("skyfire:config_hash") == "abc"
    raw = path.read_bytes()[:4000]  # the EXR header: attribute name, then its type name
    assert b"chromaticities\0chromaticities\0" in raw
    assert b"worldToCamera\0m44f\0" in raw and b"worldToNDC\0m44f\0" in raw
    assert spec.getattribute("chromaticities") == pytest.approx(export.REC709_CHROMATICITIES)
    w2c = np.array(spec.getattribute("worldToCamera")).reshape(4, 4)
    w2ndc = np.array(spec.getattribute("worldToNDC")).reshape(4, 4)
    # points along the rays through pixel centres, at several distances: in camera space
    # they lie at +z along the view, and in NDC at the pixel centres over the image size
    px, py = np.meshgrid(np.arange(9) + 0.5, np.arange(5) + 0.5)
    origin, dirs = camera.rays(px, py)
    for distance in (0.5, 3.0, 40.0):
        world = np.concatenate([origin + distance * dirs, np.ones(px.shape + (1,))], -1)
        cam = world @ w2c
        np.testing.assert_allclose(np.linalg.norm(cam[..., :3], axis=-1), distance, rtol=1e-5)
        assert np.all(cam[..., 2] > 0)
        np.testing.assert_allclose(cam[2, 4, :3] / distance, [0, 0, 1], atol=1e-6)  # the centre ray is +z
        ndc = world @ w2ndc
        np.testing.assert_allclose(ndc[..., 0] / ndc[..., 3], px / 9, atol=1e-5)
        np.testing.assert_allclose(ndc[..., 1] / ndc[..., 3], py / 5, atol=1e-5)
    # +x is the image's right, +y its up
    right = np.append(camera.position + camera.basis()[0], 1) @ w2c
    up = np.append(camera.position + camera.basis()[1], 1) @ w2c
    np.testing.assert_allclose(right[:3], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(up[:3], [0, 1, 0], atol=1e-6)


@pytest.mark.parametrize("way", ["float", "clamp"])
def test_values_beyond_half_are_kept(tmp_path, way):
    rgba, aovs = frame_with_aovs()
    rgba[1, 2, 0] = 1e6
    aovs["emission"][2, 3, 1] = 7e4
    out = OutputSettings(path=tmp_path / "f.####.exr", aovs=["emission", "depth"], half_overflow=way)
    (path,), overflow = out.write(1, rgba, aovs=aovs)
    assert overflow == way
    pixels, spec = read(path)
    layer = {n: pixels[..., i] for i, n in enumerate(spec.channelnames)}
    assert all(np.all(np.isfinite(v)) for n, v in layer.items() if n != "depth.Z")
    assert spec.channelformat(0) == oiio.TypeDesc(way if way == "float" else "half")
    if way == "float":
        assert layer["R"][1, 2] == 1e6 and layer["emission.G"][2, 3] == np.float32(7e4)
    else:
        assert layer["R"][1, 2] == 65504 and layer["emission.G"][2, 3] == 65504
    # a frame within half's range stays half, silently
    small, aovs = frame_with_aovs(seed=1)
    assert out.write(2, small, aovs=aovs).overflow is None
    assert read(out.frame_path(2))[1].channelformat(0) == oiio.TypeDesc("half")
    # an infinite depth is no overflow
    assert not export.exceeds_half(np.full((2, 2), np.inf))


def test_unwritable_output_folder_is_reported(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(OSError, match=r"output folder .*file.*cannot be written"):
        export.check_writable([tmp_path / "file" / "f.0001.exr"])
    export.check_writable([tmp_path / "new" / "f.0001.exr"])
    assert list((tmp_path / "new").iterdir()) == []  # made, the probe gone


def test_movie(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    frames = [np.full((9, 13, 3), 40 * i, np.uint8) for i in range(5)]  # odd sizes are padded
    path = export.write_movie(tmp_path / "m.mp4", iter(frames), fps=12.0)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert meta["size"] == (14, 10) and meta["fps"] == 12.0
    back = [np.frombuffer(f, np.uint8).reshape(10, 14, 3) for f in reader]
    assert len(back) == 5
    for i, f in enumerate(back):
        assert abs(float(f[:9, :13].mean()) - 40 * i) < 3
    with pytest.raises(FileExistsError):
        export.write_movie(path, iter(frames), fps=12.0)
    assert [p.name for p in tmp_path.iterdir()] == ["m.mp4"]


# -- pipelines/exr.py against OpenImageIO's writer and two independent readers -------------

def awkward_frame(h: int, w: int, seed: int = 0):
    """rgba and every AOV layer holding what a writer can get wrong: signed zeros, half
    subnormals, values that round to half's infinity, infinities; a smooth part (zlib
    compresses its chunks) and a noisy one (stored as they are)."""
    rng = np.random.default_rng(seed)
    rgba, aovs = frame_with_aovs(h, w, seed=seed)
    rgba[: h // 2] = np.linspace(0, 1, w, dtype=np.float32)[:, None]  # smooth rows
    special = np.array([0.0, -0.0, 3e-7, -6e-8, 7e4, -np.inf, np.inf, 65504, 1e-3], np.float32)
    flat = rgba.reshape(-1)
    flat[rng.choice(flat.size, min(flat.size, 2 * special.size), replace=False)] = np.resize(special, min(
        flat.size, 2 * special.size))
    aovs["depth"].reshape(-1)[0] = 1e30  # float: beyond half, kept
    return rgba, aovs


def header_metadata():
    """frame_metadata of a scene with every kind of value, and values of each other kind
    a header may carry (vectors of sizes OpenImageIO types apart, a long name, a bool)."""
    camera = Camera(position=[1, 2, -4], look_at=[0.2, 0.1, 0.3], fov_y=35.0, width=9, height=5)
    settings = RenderSettings(method="raytrace", step=0.5, multiple_scattering={"octaves": 3, "a": 0.5})
    md = frame_metadata(frame=12, time=0.5, scene=Scene(camera), settings=settings, device="PoCL / cpu",
                        seconds=1.25, timings={"sweep": 0.75}, ways={"composite": "slices"}, fps=24.0,
                        config_hash="ab" * 32, config="/x/shot.toml")
    md.update({"skyfire:test:pair": (1.5, -2.0), "skyfire:test:five": np.arange(5.0) / 3, "skyfire:test:flag": True,
               "skyfire:test:nine": np.arange(9.0), "skyfire:test:a_name_longer_than_31_bytes": -7})
    return md


def oiio_attributes(spec) -> dict:
    """{name: (type, value)} of a header as OpenImageIO reads it (DateTime aside: the
    second it was written)."""
    return {a.name: (str(a.type), a.value) for a in spec.extra_attribs if a.name != "DateTime"}


# every codec of pipelines/exr.py, "zip" and "zips" with every deflate installed
CODECS = [(c, d) for c in exr.COMPRESSIONS for d in (exr.DEFLATERS if c != "none" else [exr.DEFLATE])]


@pytest.mark.parametrize("compression, deflate", CODECS)
@pytest.mark.parametrize("dtype", export.EXR_DTYPES)
@pytest.mark.parametrize("h, w", [(1, 1), (1001, 3), (5, 17)])
def test_exr_writer_matches_openimageio(tmp_path, monkeypatch, compression, deflate, dtype, h, w):
    monkeypatch.setattr(exr, "DEFLATE", deflate)
    rgba, aovs = awkward_frame(h, w)
    md = header_metadata()
    path = write_exr(tmp_path / "ours.exr", rgba, dtype=dtype, metadata=md, compression=compression, aovs=aovs)
    theirs = export._save_exr(tmp_path / "oiio.exr", (rgba, aovs, dtype), md, compression, False)
    (ours_pixels, ours), (oiio_pixels, spec) = read(path), read(theirs)
    assert list(ours.channelnames) == list(spec.channelnames)
    assert [str(ours.channelformat(i)) for i in range(ours.nchannels)] == \
        [str(spec.channelformat(i)) for i in range(spec.nchannels)]
    # bit for bit: what was written (rounded to half by NumPy, to nearest even), and what
    # OpenImageIO writes
    want = {c: rgba[..., i] for i, c in enumerate("RGBA")}
    want.update({f"{n}.{c}": aovs[n][..., i] for n in aovs for i, c in enumerate(export.AOV_CHANNELS[n])})
    for i, name in enumerate(ours.channelnames):
        with np.errstate(over="ignore"):  # 7e4 rounds to half's infinity, as the writer's
            expected = want[name] if dtype == "float" or name == "depth.Z" else want[name].astype(np.float16)
        np.testing.assert_array_equal(ours_pixels[..., i].view(np.uint32),
                                      expected.astype(np.float32).view(np.uint32), err_msg=name)
    np.testing.assert_array_equal(ours_pixels.view(np.uint32), oiio_pixels.view(np.uint32))
    assert oiio_attributes(ours) == oiio_attributes(spec)
    assert ours.getattribute("compression") == compression and "DateTime" in {a.name for a in ours.extra_attribs}


@pytest.mark.parametrize("compression, deflate", CODECS)
def test_exr_writer_read_by_openexr(tmp_path, monkeypatch, compression, deflate):
    """The OpenEXR library's own Python reader (PyPI's OpenEXR), a second reader."""
    openexr = pytest.importorskip("OpenEXR")
    monkeypatch.setattr(exr, "DEFLATE", deflate)
    rgba, aovs = awkward_frame(37, 19, seed=3)
    md = header_metadata()
    path = write_exr(tmp_path / "f.exr", rgba, metadata=md, compression=compression, aovs=aovs)
    with openexr.File(str(path), separate_channels=True) as f:
        # copies: the File's header and pixels go with it
        header, channels = dict(f.header()), {k: np.array(v.pixels) for k, v in f.channels().items()}
    assert header["compression"] == getattr(openexr, {"none": "NO", "zips": "ZIPS", "zip": "ZIP"}[compression]
                                            + "_COMPRESSION")
    want = {c: rgba[..., i] for i, c in enumerate("RGBA")}
    want.update({f"{n}.{c}": aovs[n][..., i] for n in aovs for i, c in enumerate(export.AOV_CHANNELS[n])})
    assert sorted(channels) == sorted(want)
    for name, pixels in channels.items():
        assert pixels.dtype == (np.float32 if name == "depth.Z" else np.float16), name
        with np.errstate(over="ignore"):
            np.testing.assert_array_equal(pixels.view(np.uint16), want[name].astype(pixels.dtype).view(np.uint16),
                                          err_msg=name)
    for name, value in md.items():
        got = header[name]
        if isinstance(value, str):
            assert got == value, name
        else:  # float32 attributes: the value rounded to float32
            np.testing.assert_array_equal(np.ravel(got), np.ravel(np.asarray(value, np.float32)), err_msg=name)
    assert np.asarray(header["worldToCamera"]).shape == (4, 4)


def test_exr_chunks_are_compressed_and_stored(tmp_path):
    """"zip" chunks that zlib shrinks are compressed, the others stored as they are; the
    file is OpenEXR's layout (magic, version with the long-names flag, offsets)."""
    bits = np.random.default_rng(0).integers(0, 0x7C00, (64, 40, 4), dtype=np.uint16)  # finite halves
    rgba = bits.view(np.float16).astype(np.float32)
    rgba[:32] = 0.5  # 2 chunks zlib shrinks, 2 of noise it cannot
    rgba[0, 0, 0] = np.inf
    encoded = exr.encode([exr.Channel(c, rgba[..., i], "half") for i, c in enumerate("RGBA")], "zip")
    raw = 16 * 40 * 4 * 2
    assert len(encoded.chunks) == 4 and encoded.half_infinite
    assert not exr.encode([exr.Channel("Y", rgba[1:, :, 0], "half")], "zip").half_infinite
    assert min(map(len, encoded.chunks)) < raw // 4 and max(map(len, encoded.chunks)) == raw
    exr.write(tmp_path / "f.exr", encoded, {"a" * 40: ("int", 1)})
    data = (tmp_path / "f.exr").read_bytes()
    assert data[:8] == bytes([0x76, 0x2F, 0x31, 0x01, 2, 4, 0, 0])
    assert data.endswith(encoded.chunks[-1])
    assert read(tmp_path / "f.exr")[1].getattribute("a" * 40) == 1


# ---------------------------------------------------------------- encodings on the device

@pytest.mark.oclgrind
@pytest.mark.parametrize("shape", [(1, 1, 4), (3, 1001, 4), (17, 5, 4)])
def test_device_half_values_are_numpys_cast(renderer, shape):
    # render/encode.py's kernel against NumPy's cast, bit for bit: every rounding case of
    # normals, subnormals, overflow, zeros, infinities and NaN, and random magnitudes
    rng = np.random.default_rng(sum(shape))
    values = (rng.standard_normal(shape) * 10.0 ** rng.integers(-9, 6, shape)).astype(np.float32)
    special = np.array([0.0, -0.0, 6e-8, 2.98e-8, 2.99e-8, -6.1e-5, 6.1035e-5, 1.0 + 2 ** -11, 1.0 + 3 * 2 ** -11,
                        65504, 65519.99, 65520, -7e4, np.inf, -np.inf, np.nan, 1e-40], np.float32)
    values.reshape(-1)[:min(values.size, special.size)] = special[:values.size]
    with np.errstate(over="ignore"):
        expected = values.astype(np.float16)
    got = renderer.encoder.half(values)
    assert got.shape == values.shape and got.dtype == np.float16
    np.testing.assert_array_equal(got.view(np.uint16), expected.view(np.uint16))


@pytest.mark.oclgrind
@pytest.mark.parametrize("exposure", [0.0, -1.0, 0.3])
def test_device_srgb_codes_are_srgb_previews(renderer, exposure):
    # the same codes as srgb_preview (whose own test is against colour-science), on
    # random values and a dense ramp over the dark end, where codes are closest
    rgba = np.random.default_rng(3).uniform(-0.1, 2.2, (7, 1001, 4)).astype(np.float32)
    rgba[:3, :, :3] = np.linspace(0, 0.05, 3 * 1001 * 3).reshape(3, 1001, 3)
    rgba[3, :3, 0] = [np.nan, np.inf, -np.inf]
    rgba[3, :3, 1:3] = 0.5
    got = renderer.encoder.srgb(rgba, 2.0 ** exposure, *export.srgb_tables(exposure))
    expected = srgb_preview(np.nan_to_num(rgba, nan=0.0), exposure)
    np.testing.assert_array_equal(got, expected)


def test_precomputed_encodings_write_the_same_files(tmp_path, renderer):
    rgba, _ = frame_with_aovs(9, 13)
    for dtype in export.EXR_DTYPES:
        out = OutputSettings(path=tmp_path / dtype / "f.####.exr", png=True, dtype=dtype, exposure=0.5)
        out.write(1, rgba)
        out.write(2, rgba, precomputed=out.precompute(rgba, renderer.encoder))
        for first, second in zip(out.paths(1), out.paths(2)):
            a, b = read(first)[0], read(second)[0]
            np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))
