"""Image and file I/O: EXR/PNG round trips, sRGB encoding, atomic writes, permissions."""

from __future__ import annotations

import json
import os
import stat
import types

import colour
import numpy as np
import OpenImageIO as oiio
import pytest

import atmos
import atmos._files
import atmos._image
from atmos._files import atomic_path, loads_json, read_json, write_text_atomic
from atmos._image import SCENE_ATTRIBUTE, decode_srgb, encode_srgb, read_image, write_image
from atmos._scene import Scene, example_scene, load_scene


@pytest.fixture
def scene():
    """A small scene with awkward floats (not round in binary) so round trips are exacting."""
    atm = atmos.preset("earth", g=0.1 + 0.2, K_M=1 / 3 * 1e-3, sun_intensity=[19.9, 20.0 + 1e-13, 21.0])
    return example_scene("sunset", width=7, height=5, atmosphere=atm).replace(view_steps=5, sun_steps=3)


@pytest.fixture
def pixels():
    """Random float32 radiance of many magnitudes, signs and a few special finite values."""
    rng = np.random.default_rng(1)
    data = (rng.standard_normal((5, 7, 3)) * 10.0 ** rng.integers(-30, 30, (5, 7, 3))).astype(np.float32)
    data[0, 0] = [0.0, -0.0, np.finfo(np.float32).max]
    data[0, 1] = [np.finfo(np.float32).tiny, np.finfo(np.float32).smallest_subnormal, -1.0]
    return data


def _raw_uint8(path):
    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    try:
        assert image.spec().format == oiio.TypeDesc(oiio.UINT8)
        return np.asarray(image.read_image(oiio.UINT8))
    finally:
        image.close()


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


# -- EXR -------------------------------------------------------------------------------


def test_exr_pixels_round_trip_bit_identical(tmp_path, pixels):
    """An EXR written and read back has bit-identical float32 pixels."""
    path = write_image(tmp_path / "a.exr", pixels)
    back, scene = read_image(path)
    assert scene is None
    assert back.dtype == np.float32 and back.shape == pixels.shape
    assert back.tobytes() == pixels.tobytes()


def test_exr_keeps_extra_channels(tmp_path, pixels):
    """Float formats store any number of channels, bit-identically."""
    four = np.concatenate([pixels, pixels[..., :1] * 2], axis=-1)
    back, _ = read_image(write_image(tmp_path / "four.exr", four))
    assert back.shape == (5, 7, 4) and back.tobytes() == four.tobytes()


def test_exr_ignores_exposure(tmp_path, pixels):
    """Exposure only affects display formats; an EXR stores the radiance as given."""
    back, _ = read_image(write_image(tmp_path / "e.exr", pixels, exposure=3.0))
    assert back.tobytes() == pixels.tobytes()


def test_exr_scene_round_trip(tmp_path, pixels, scene):
    """The scene in an EXR header comes back identical through read_image and load_scene."""
    path = write_image(tmp_path / "s.exr", pixels, scene=scene)
    _, from_header = read_image(path)
    assert from_header.to_dict() == scene.to_dict()
    loaded = load_scene(path)
    assert loaded.to_dict() == scene.to_dict()
    for key in atmos.PARAMETER_KEYS:
        a, b = getattr(scene.atmosphere, key), getattr(loaded.atmosphere, key)
        assert a.tobytes() == b.tobytes(), key
    assert loaded.camera.width == 7 and loaded.camera.height == 5
    assert (loaded.view_steps, loaded.sun_steps) == (5, 3)


def test_exr_header_is_plain_json(tmp_path, pixels, scene):
    """The atmos:scene attribute is the scene's to_dict() as JSON text."""
    path = write_image(tmp_path / "h.exr", pixels, scene=scene)
    image = oiio.ImageInput.open(str(path))
    try:
        header = image.spec().getattribute(SCENE_ATTRIBUTE)
    finally:
        image.close()
    assert json.loads(header) == scene.to_dict()


def test_exr_with_corrupt_scene_header_is_an_input_error(tmp_path, pixels):
    """An EXR whose atmos:scene header is not JSON raises InputError naming the header."""
    path = tmp_path / "bad.exr"
    spec = oiio.ImageSpec(7, 5, 3, oiio.FLOAT)
    spec.attribute(SCENE_ATTRIBUTE, '{"atmosphere": ')
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(pixels)
    out.close()
    with pytest.raises(atmos.InputError) as e:
        read_image(path)
    assert SCENE_ATTRIBUTE in e.value.field


def test_scene_json_round_trip(tmp_path, scene):
    """Scene.to_json then load_scene gives back an identical scene."""
    path = tmp_path / "scene.json"
    scene.to_json(path)
    assert load_scene(path).to_dict() == scene.to_dict()
    assert Scene.from_dict(read_json(path)).to_dict() == scene.to_dict()


def test_scene_with_numpy_numbers_serialises(tmp_path, pixels, scene):
    """A scene built from NumPy integers and arrays still writes valid JSON (file and EXR header)."""
    numpy_scene = scene.replace(view_steps=np.int64(4), sun_steps=np.int32(2), sun_direction=np.array([1.0, 0.5, 0.25]))
    numpy_scene.to_json(tmp_path / "np.json")
    assert json.loads((tmp_path / "np.json").read_text())["view_steps"] == 4
    _, back = read_image(write_image(tmp_path / "np.exr", pixels, scene=numpy_scene))
    assert back.to_dict() == numpy_scene.to_dict()
    assert (type(back.view_steps), type(numpy_scene.sun_steps)) == (int, int)


def test_hdr_round_trip_within_rgbe_precision(tmp_path):
    """An .hdr (RGBE) file reads back as linear float within its precision (8 bits below the largest channel)."""
    radiance = np.random.default_rng(2).uniform(0.01, 50.0, (4, 6, 3)).astype(np.float32)
    back, _ = read_image(write_image(tmp_path / "a.hdr", radiance))
    assert back.shape == radiance.shape
    assert np.all(np.abs(back - radiance) <= radiance.max(axis=-1, keepdims=True) / 128)


# -- PNG and other display formats -----------------------------------------------------


def test_png_applies_exposure_then_srgb(tmp_path):
    """A PNG pixel is round(255·sRGB(clip(exposure·radiance))) with colour-science's sRGB curve."""
    radiance = np.zeros((2, 3, 3), np.float32)
    radiance[0, 0] = [0.1, 0.2, 0.004]
    radiance[0, 1] = [0.5, 1.0, -1.0]
    radiance[1, 2] = [0.0011, 0.3, 0.05]
    exposure = 2.5
    path = write_image(tmp_path / "a.png", radiance, exposure=exposure)
    raw = _raw_uint8(path)
    assert raw.shape == (2, 3, 3)
    expected = colour.cctf_encoding(np.clip(radiance.astype(np.float64) * exposure, 0, 1), function="sRGB")
    np.testing.assert_array_equal(raw, np.round(expected * 255).astype(np.uint8))
    # A known value: 0.1 × 2.5 = 0.25 linear is 137/255 in sRGB; the clipped ones are 255 and 0.
    assert raw[0, 0, 0] == round(float(colour.cctf_encoding(0.25, function="sRGB")) * 255) == 137
    assert raw[0, 1].tolist() == [255, 255, 0]


def test_png_reads_back_linear_within_quantisation(tmp_path):
    """Reading a PNG decodes sRGB to linear, equal to the written radiance up to 8-bit quantisation."""
    radiance = np.random.default_rng(3).uniform(0.0, 1.2, (6, 5, 3)).astype(np.float32)
    exposure = 0.7
    back, _ = read_image(write_image(tmp_path / "q.png", radiance, exposure=exposure))
    assert back.dtype == np.float32 and back.shape == radiance.shape
    target = np.clip(radiance.astype(np.float64) * exposure, 0, 1)
    # In sRGB code values the error is at most half a step; in linear, decode the neighbours.
    encoded_back = colour.cctf_encoding(back.astype(np.float64), function="sRGB")
    assert np.max(np.abs(encoded_back - colour.cctf_encoding(target, function="sRGB"))) <= 0.5 / 255 + 1e-6
    codes = np.round(colour.cctf_encoding(target, function="sRGB") * 255)
    np.testing.assert_allclose(back, decode_srgb(codes / 255), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("suffix", [".tif", ".jpg"])
def test_other_display_formats_are_srgb_8_bit(tmp_path, suffix):
    """TIFF and JPEG are written as 8-bit sRGB and read back as linear float32."""
    radiance = np.full((8, 8, 3), 0.25, np.float32)
    path = write_image(tmp_path / f"a{suffix}", radiance)
    assert _raw_uint8(path).shape == (8, 8, 3)
    back, _ = read_image(path)
    np.testing.assert_allclose(back, 0.25, atol=0.01)


def test_encode_decode_srgb_are_inverse_on_codes():
    """decode_srgb of every 8-bit code re-encodes to the same code."""
    codes = np.arange(256)
    np.testing.assert_array_equal(encode_srgb(decode_srgb(codes / 255.0)), codes)


@pytest.mark.parametrize("exposure", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_exposure_is_an_input_error(tmp_path, exposure):
    """A non-positive or non-finite exposure raises InputError('exposure') and writes nothing."""
    with pytest.raises(atmos.InputError) as e:
        write_image(tmp_path / "x.png", np.zeros((2, 2, 3)), exposure=exposure)
    assert e.value.field == "exposure"
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("shape", [(4, 3), (0, 3, 3), (3, 0, 3), (2, 2, 2, 3)])
def test_bad_image_shape_is_an_image_file_error(tmp_path, shape):
    """Radiance that is not (H, W, C) with H, W >= 1 raises ImageFileError and writes nothing."""
    with pytest.raises(atmos.ImageFileError):
        write_image(tmp_path / "x.exr", np.zeros(shape))
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(
    "name, field",
    [("x.bmp", "output"), ("x", "output"), ("missing/x.exr", "output"), (".", "output")],
)
def test_bad_output_paths_are_input_errors(tmp_path, name, field):
    """Unsupported extensions, missing folders and directories are InputErrors naming the field."""
    with pytest.raises(atmos.InputError) as e:
        write_image(tmp_path / name, np.zeros((2, 2, 3)))
    assert e.value.field == field
    assert _listing(tmp_path) == []


def test_read_image_errors_name_the_file(tmp_path):
    """Missing files, directories and non-images raise ImageFileError naming the path."""
    (tmp_path / "text.exr").write_text("not an image")
    (tmp_path / "empty.png").write_bytes(b"")
    for path in (tmp_path / "missing.exr", tmp_path, tmp_path / "text.exr", tmp_path / "empty.png"):
        with pytest.raises(atmos.ImageFileError) as e:
            read_image(path)
        assert e.value.field == str(path)
        assert "\n" not in str(e.value)


def test_image_size_is_checked_from_the_header_before_any_pixel_is_decoded(tmp_path, monkeypatch, pixels, scene):
    """read_image_header gives size, channels and scene without decoding; read_image refuses an
    image of more than max_pixels (default MAX_PIXELS, the largest camera) from its header, and
    load_scene of an EXR never decodes its pixels."""
    path = write_image(tmp_path / "a.exr", pixels, scene=scene)
    height, width, channels = pixels.shape

    def no_decoding(self, *args, **kwargs):
        raise AssertionError("pixels were decoded")

    monkeypatch.setattr(oiio.ImageInput, "read_image", no_decoding)
    header = atmos._image.read_image_header(path)
    assert (header.width, header.height, header.channels, header.integer) == (width, height, channels, False)
    assert header.scene.to_dict() == scene.to_dict()
    assert load_scene(path).to_dict() == scene.to_dict()
    with pytest.raises(atmos.ImageFileError, match=rf"has {width}×{height} pixels, more than the {width * height - 1} allowed"):
        read_image(path, "target", max_pixels=width * height - 1)


def test_json_nesting_is_bounded_before_parsing():
    """A document nested deeper than MAX_JSON_DEPTH (64) is refused naming the field, however deep
    (100 000 levels would exhaust Python's recursion); 64 levels and brackets inside strings are
    fine."""
    from atmos._files import MAX_JSON_DEPTH, json_depth

    assert loads_json("[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH, "x") is not None
    assert loads_json('{"a": "' + "[" * 1000 + '"}', "x") == {"a": "[" * 1000}
    for depth in (MAX_JSON_DEPTH + 1, 100_000):
        with pytest.raises(atmos.InputError, match="^x: is nested deeper than 64 levels"):
            loads_json("[" * depth + "]" * depth, "x")
    assert json_depth(r'{"a": [{"b": "x\"]]"}], "c": [[]]}') == 3  # an escaped quote inside a string


def test_load_scene_of_exr_without_scene_is_a_scene_error(tmp_path, pixels):
    """load_scene of an EXR that carries no scene raises SceneError naming the file."""
    path = write_image(tmp_path / "plain.exr", pixels)
    with pytest.raises(atmos.SceneError) as e:
        load_scene(path)
    assert e.value.field == str(path)


# -- strict JSON -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"a": NaN}', "NaN"),
        ('{"a": -Infinity}', "Infinity"),
        ('{"a": 1, "a": 2}', "duplicate"),
        ('{"a": 1', "not valid JSON"),
        ("", "not valid JSON"),
    ],
)
def test_loads_json_is_strict(text, message):
    """NaN/Infinity literals, duplicate keys and malformed text raise InputError naming the field."""
    with pytest.raises(atmos.InputError) as e:
        loads_json(text, "thing")
    assert e.value.field == "thing" and message in e.value.rule


def test_loads_json_overflowing_numbers_become_infinite():
    """Numbers beyond float range (1e400, or a 400-digit integer) parse as ±inf so validators reject them."""
    zeros = "0" * 400
    data = loads_json(f"[1e400, -1e400, 1{zeros}, -1{zeros}, 12]", "x")
    assert data == [float("inf"), float("-inf"), float("inf"), float("-inf"), 12]
    assert isinstance(data[-1], int)


def test_read_json_errors(tmp_path):
    """read_json names the file for missing, empty, directory and non-UTF-8 inputs."""
    (tmp_path / "empty.json").write_text("  \n")
    (tmp_path / "binary.json").write_bytes(b"\xff\xfe\x00")
    for path, rule in [
        (tmp_path / "missing.json", "does not exist"),
        (tmp_path / "empty.json", "empty"),
        (tmp_path, "directory"),
        (tmp_path / "binary.json", "UTF-8"),
    ]:
        with pytest.raises(atmos.InputError) as e:
            read_json(path)
        assert e.value.field == str(path) and rule in e.value.rule


# -- atomic writes ---------------------------------------------------------------------


class _Boom(RuntimeError):
    pass


def _failing_oiio(monkeypatch):
    """Make OpenImageIO write part of the image and then fail, inside atomic_path's block."""

    class FailingOutput:
        def __init__(self, real):
            self._real = real

        def open(self, *args):
            return self._real.open(*args)

        def write_image(self, data):
            self._real.write_scanline(0, 0, np.ascontiguousarray(data[0]))
            raise _Boom("disk on fire")

        def close(self):
            return self._real.close()

        def geterror(self):
            return self._real.geterror()

    fake = types.SimpleNamespace(**{k: getattr(oiio, k) for k in dir(oiio) if not k.startswith("__")})
    fake.ImageOutput = types.SimpleNamespace(create=lambda name: FailingOutput(oiio.ImageOutput.create(name)))
    monkeypatch.setattr(atmos._image, "oiio", fake)


@pytest.mark.parametrize("suffix", [".exr", ".png"])
def test_failed_image_write_leaves_existing_file_untouched(tmp_path, monkeypatch, pixels, suffix):
    """An exception while writing an image leaves the existing file as it was and no temporary file."""
    path = tmp_path / f"out{suffix}"
    write_image(path, np.abs(pixels) % 1)
    before = path.read_bytes()
    listing = _listing(tmp_path)
    _failing_oiio(monkeypatch)
    with pytest.raises(_Boom):
        write_image(path, np.zeros_like(pixels))
    assert path.read_bytes() == before
    assert _listing(tmp_path) == listing


def test_failed_image_write_creates_nothing(tmp_path, monkeypatch, pixels):
    """An exception while writing a new image leaves the folder empty."""
    _failing_oiio(monkeypatch)
    with pytest.raises(_Boom):
        write_image(tmp_path / "new.exr", pixels)
    assert _listing(tmp_path) == []


def test_failed_text_write_leaves_existing_file_untouched(tmp_path, monkeypatch, scene):
    """An exception half-way through writing JSON (scene or atmosphere) keeps the old file, no temp file."""
    path = tmp_path / "scene.json"
    path.write_text("old contents")

    def half_then_fail(self, text, encoding=None):
        with open(self, "w", encoding=encoding) as f:
            f.write(text[: len(text) // 2])
        raise _Boom("interrupted")

    monkeypatch.setattr(type(path), "write_text", half_then_fail)
    for write in (lambda: scene.to_json(path), lambda: scene.atmosphere.to_json(path), lambda: write_text_atomic(path, "{}")):
        with pytest.raises(_Boom):
            write()
        assert path.read_bytes() == b"old contents"
        assert _listing(tmp_path) == ["scene.json"]


@pytest.mark.parametrize("exc", [_Boom, KeyboardInterrupt])
def test_atomic_path_cleans_up_on_any_exception(tmp_path, exc):
    """atomic_path removes its temporary file on any exception, KeyboardInterrupt included."""
    path = tmp_path / "data.exr"
    path.write_bytes(b"original")
    with pytest.raises(exc):
        with atomic_path(path) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".exr" and tmp != path
            tmp.write_bytes(b"partial")
            raise exc()
    assert path.read_bytes() == b"original"
    assert _listing(tmp_path) == ["data.exr"]


def test_failed_rename_leaves_no_temp_file(tmp_path, monkeypatch):
    """If the final rename fails, the temporary file is removed and the target untouched."""
    path = tmp_path / "t.json"
    path.write_text("old")

    def fail(*args, **kwargs):
        raise OSError("rename failed")

    monkeypatch.setattr(atmos._files.os, "replace", fail)
    with pytest.raises(atmos.InputError, match="cannot write .*: rename failed"):  # an OSError, reported as bad output
        write_text_atomic(path, "new")
    monkeypatch.undo()
    assert path.read_text() == "old"
    assert _listing(tmp_path) == ["t.json"]


def test_successful_writes_replace_and_leave_no_temp_files(tmp_path, pixels, scene):
    """Successful writes replace the target and leave only the written files."""
    (tmp_path / "a.exr").write_bytes(b"stale")
    write_image(tmp_path / "a.exr", pixels, scene=scene)
    write_image(tmp_path / "a.png", pixels)
    scene.to_json(tmp_path / "s.json")
    scene.atmosphere.to_json(tmp_path / "atm.json")
    assert _listing(tmp_path) == ["a.exr", "a.png", "atm.json", "s.json"]
    assert read_image(tmp_path / "a.exr")[0].tobytes() == pixels.tobytes()


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077], ids=["022", "002", "077"])
def test_written_files_have_umask_permissions(tmp_path, pixels, scene, umask):
    """Written files get the usual mode (0666 minus the umask), not mkstemp's 0600."""
    old = os.umask(umask)
    try:
        write_image(tmp_path / "a.exr", pixels, scene=scene)
        write_image(tmp_path / "a.png", pixels)
        scene.to_json(tmp_path / "s.json")
        scene.atmosphere.to_json(tmp_path / "atm.json")
    finally:
        os.umask(old)
    for path in tmp_path.iterdir():
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask, path.name
