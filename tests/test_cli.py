"""The ``atmos`` command line: a catalogue of bad inputs, and the render/demo happy paths."""

from __future__ import annotations

import copy
import dataclasses
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

import atmos
from atmos._app._cli import main
from atmos._image import SCENE_ATTRIBUTE, encode_srgb, read_image, write_image
from atmos._scene import Scene, load_scene

SCENE = {
    "atmosphere": "earth",
    "camera": {"position": [0, 0, 20000], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_deg": 40, "width": 8, "height": 6},
    "sun_direction": [1, 0.3, 0.5],
}
SENTINEL = b"pre-existing output, must survive"
_DELETE = object()


def scene_with(**changes) -> str:
    """SCENE as JSON text, with dotted keys (``camera.fov_deg``, ``atmosphere.g``) set or deleted (None)."""
    data = copy.deepcopy(SCENE)
    for dotted, value in changes.items():
        *parents, key = dotted.split(".")
        target = data
        for parent in parents:
            if isinstance(target.get(parent), str):
                target[parent] = {"preset": target[parent]}
            target = target[parent]
        if value is _DELETE:
            del target[key]
        else:
            target[key] = value
    return json.dumps(data)



def scene_with_literal(dotted: str, literal: str) -> str:
    """SCENE as JSON text with ``dotted`` set to a raw JSON ``literal`` (``1e400``, ``NaN``, ``[NaN, 0, 0]``)."""
    return scene_with(**{dotted: "@literal@"}).replace('"@literal@"', literal)


def _exr_with_header(header: str) -> Callable[[Path], None]:
    def make(path: Path) -> None:
        spec = oiio.ImageSpec(4, 3, 3, oiio.FLOAT)
        spec.attribute(SCENE_ATTRIBUTE, header)
        out = oiio.ImageOutput.create(str(path))
        assert out.open(str(path), spec) and out.write_image(np.zeros((3, 4, 3), np.float32))
        out.close()

    return make


def _plain_exr(path: Path) -> None:
    write_image(path, np.zeros((3, 4, 3), np.float32))


def _png(path: Path) -> None:
    write_image(path, np.full((3, 4, 3), 0.5, np.float32))


def _target(width: int = 8, height: int = 6, scene: bool = True) -> Callable[[Path], None]:
    """An EXR fit target of SCENE's camera (or of another size), with SCENE in its header."""

    def make(path: Path) -> None:
        header = Scene.from_dict(json.loads(GOOD)) if scene else None
        write_image(path, np.full((height, width, 3), 0.1, np.float32), scene=header)

    return make


def fit_case(field: str, *extra: str, files: dict | None = None, output: str = "f.json") -> Case:
    """`atmos fit t.exr -o f.json EXTRA...` with an 8×6 target that carries SCENE."""
    return Case(["fit", "t.exr", "-o", "f.json", "--quiet", *extra], field, {"t.exr": _target(), **(files or {})},
                output=output, command="fit")


def export_case(atmosphere_json: str, field: str, *extra: str) -> Case:
    return Case(["export", "atm.json", "--target", "glsl", "-o", "out.glsl", *extra], field, {"atm.json": atmosphere_json},
                output="out.glsl", command="export")


@dataclasses.dataclass
class Case:
    """One bad invocation: files to create, the arguments, the field the error must name."""

    argv: list[str]
    field: str
    files: dict[str, str | bytes | Callable[[Path], None]] = dataclasses.field(default_factory=dict)
    output: str | None = "out.exr"  # what must not appear (and, if it exists, must not change)
    output_is_folder: bool = False
    command: str | None = "render"


def render_case(scene_text: str | bytes | Callable[[Path], None], field: str, *extra: str, name: str = "scene.json") -> Case:
    return Case(["render", name, "-o", "out.exr", *extra], field, {name: scene_text})


GOOD = json.dumps(SCENE)
HUGE_INT = "1" + "0" * 400

CATALOGUE = [
    # -- the scene file itself ---------------------------------------------------------
    pytest.param(Case(["render", "missing.json", "-o", "out.exr"], "missing.json"), id="missing-file"),
    pytest.param(render_case("", "scene.json"), id="empty-file"),
    pytest.param(render_case(" \n\t\n", "scene.json"), id="whitespace-file"),
    pytest.param(render_case("hello, world", "scene.json"), id="not-json"),
    pytest.param(render_case(GOOD[: len(GOOD) // 2], "scene.json"), id="truncated-json"),
    pytest.param(render_case(GOOD.replace("0.3", "NaN"), "scene.json"), id="nan-literal"),
    pytest.param(render_case(GOOD.replace("20000", "Infinity"), "scene.json"), id="infinity-literal"),
    pytest.param(render_case(GOOD.replace('"position": [0,', '"position": [-Infinity,'), "scene.json"), id="minus-infinity-literal"),
    pytest.param(render_case(GOOD[:-1] + ', "sun_steps": 4, "sun_steps": 5}', "scene.json"), id="duplicate-key"),
    pytest.param(render_case(GOOD.replace('"fov_deg": 40', '"fov_deg": 40, "fov_deg": 41'), "scene.json"), id="duplicate-camera-key"),
    pytest.param(render_case(b"\x89PNG\r\n\x1a\n\xff\xfe", "scene.json"), id="binary-file"),
    pytest.param(render_case(_png, "pic.png", name="pic.png"), id="png-as-scene"),
    pytest.param(Case(["render", ".", "-o", "out.exr"], "."), id="scene-is-a-directory"),
    pytest.param(render_case("[1, 2, 3]", "scene"), id="scene-not-an-object"),
    pytest.param(render_case('"earth"', "scene"), id="scene-is-a-string"),
    # -- scene structure ---------------------------------------------------------------
    pytest.param(render_case(scene_with(exposure=2), "exposure"), id="unknown-top-level-key"),
    pytest.param(render_case(scene_with(**{"atmosphere.k_r": 1e-4}), "k_r"), id="unknown-atmosphere-key"),
    pytest.param(render_case(scene_with(**{"camera.zoom": 2}), "camera.zoom"), id="unknown-camera-key"),
    pytest.param(render_case(scene_with(camera=_DELETE), "camera"), id="missing-camera"),
    pytest.param(render_case(scene_with(sun_direction=_DELETE), "sun_direction"), id="missing-sun"),
    pytest.param(render_case(scene_with(**{"camera.look_at": _DELETE}), "camera.look_at"), id="missing-look-at"),
    pytest.param(render_case(scene_with(version=2), "version"), id="future-version"),
    pytest.param(render_case(scene_with(camera=[0, 0, 20000]), "camera"), id="camera-not-an-object"),
    # -- atmosphere: types and shapes --------------------------------------------------
    pytest.param(render_case(scene_with(**{"atmosphere.K_R": "1e-4"}), "K_R"), id="string-for-K_R"),
    pytest.param(render_case(scene_with(**{"atmosphere.K_R": True}), "K_R"), id="bool-for-K_R"),
    pytest.param(render_case(scene_with(**{"atmosphere.K_R": None}), "K_R"), id="null-for-K_R"),
    pytest.param(render_case(scene_with(**{"atmosphere.g": [0.5, 0.5, 0.5]}), "g"), id="list-for-scalar"),
    pytest.param(render_case(scene_with(**{"atmosphere.g": {"value": 0.5}}), "g"), id="object-for-scalar"),
    pytest.param(render_case(scene_with(**{"atmosphere.wavelengths": [0.5] * 65}), "wavelengths"), id="65-wavelengths"),
    pytest.param(render_case(scene_with(**{"atmosphere.sun_intensity": [1, 2, 3, 4]}), "sun_intensity"), id="four-intensities"),
    pytest.param(render_case(scene_with(**{"atmosphere.wavelengths": [True, 0.55, 0.44]}), "wavelengths"), id="bool-in-vector"),
    pytest.param(render_case(scene_with(**{"atmosphere.wavelengths": ["0.68", "0.55", "0.44"]}), "wavelengths"), id="strings-in-vector"),
    pytest.param(render_case(scene_with(**{"atmosphere.wavelengths": [[0.68, 0.55, 0.44]]}), "wavelengths"), id="nested-vector"),
    pytest.param(render_case(scene_with(atmosphere=42), "atmosphere"), id="atmosphere-is-a-number"),
    pytest.param(render_case(scene_with(atmosphere="mars"), "atmosphere"), id="unknown-preset"),
    pytest.param(render_case(scene_with(atmosphere={"preset": "mars", "g": 0.5}), "atmosphere"), id="unknown-preset-in-object"),
    pytest.param(render_case(scene_with(atmosphere={"preset": 1}), "atmosphere.preset"), id="preset-not-a-string"),
    # -- atmosphere: bounds ------------------------------------------------------------
    pytest.param(render_case(scene_with(**{"atmosphere.K_R": -1e-5}), "K_R"), id="negative-K_R"),
    pytest.param(render_case(scene_with(**{"atmosphere.K_M": -0.001}), "K_M"), id="negative-K_M"),
    pytest.param(render_case(scene_with(**{"atmosphere.g": 1}), "g"), id="g=1"),
    pytest.param(render_case(scene_with(**{"atmosphere.g": -1.0}), "g"), id="g=-1"),
    pytest.param(render_case(scene_with(**{"atmosphere.H_R": 0}), "H_R"), id="H_R=0"),
    pytest.param(render_case(scene_with(**{"atmosphere.H_M": -1.2}), "H_M"), id="negative-H_M"),
    pytest.param(render_case(scene_with(**{"atmosphere.wavelengths": [0.68, 0, 0.44]}), "wavelengths"), id="zero-wavelength"),
    pytest.param(render_case(scene_with(**{"atmosphere.surface_color": -0.1}), "surface_color"), id="negative-surface"),
    pytest.param(render_case(scene_with(**{"atmosphere.atmosphere_radius": 6360}), "atmosphere_radius"), id="atmosphere-radius-equals-planet"),
    pytest.param(render_case(scene_with(**{"atmosphere.atmosphere_radius": 6000}), "atmosphere_radius"), id="atmosphere-radius-below-planet"),
    pytest.param(render_case(scene_with(**{"atmosphere.planet_radius": 0}), "planet_radius"), id="planet-radius-zero"),
    pytest.param(render_case(scene_with_literal("atmosphere.K_R", "1e400"), "K_R"), id="overflowing-float"),
    pytest.param(render_case(scene_with_literal("atmosphere.K_M", HUGE_INT), "K_M"), id="overflowing-integer"),
    # -- sun -------------------------------------------------------------------------
    pytest.param(render_case(scene_with(sun_direction=[0, 0, 0]), "sun_direction"), id="zero-sun"),
    pytest.param(render_case(scene_with(sun_direction=[0.0, -0.0, 0]), "sun_direction"), id="signed-zero-sun"),
    pytest.param(render_case(scene_with_literal("sun_direction", "[NaN, 0, 0]"), "scene.json"), id="nan-sun"),
    pytest.param(render_case(scene_with_literal("sun_direction", "[1e400, 0, 0]"), "sun_direction"), id="infinite-sun"),
    pytest.param(render_case(scene_with_literal("sun_direction", f"[0, {HUGE_INT}, 0]"), "sun_direction"), id="huge-integer-sun"),
    pytest.param(render_case(scene_with(sun_direction=[1, 0]), "sun_direction"), id="short-sun"),
    pytest.param(render_case(scene_with(sun_direction=None), "sun_direction"), id="null-sun"),
    pytest.param(render_case(scene_with(sun_direction="up"), "sun_direction"), id="string-sun"),
    pytest.param(
        render_case(scene_with(sun_direction=[True, False, False]), "sun_direction", "--view-steps", "6", "--sun-steps", "3"),
        id="bool-sun",
    ),
    # -- camera ----------------------------------------------------------------------
    pytest.param(render_case(scene_with(**{"camera.position": [0, 0, 100]}), "camera.position"), id="camera-inside-planet"),
    pytest.param(render_case(scene_with(**{"camera.position": [0, 0, 6360]}), "camera.position"), id="camera-on-surface"),
    pytest.param(render_case(scene_with(**{"camera.position": [0, 20000]}), "camera.position"), id="short-position"),
    pytest.param(render_case(scene_with(**{"camera.position": [True, 0, 20000]}), "camera.position"), id="bool-in-position"),
    pytest.param(render_case(scene_with(**{"camera.position": "far"}), "camera.position"), id="string-position"),
    pytest.param(render_case(scene_with_literal("camera.position", "[0, 0, 1e400]"), "camera.position"), id="infinite-position"),
    pytest.param(render_case(scene_with(**{"camera.up": [0, 0, 1]}), "camera.up"), id="up-parallel-to-view"),
    pytest.param(render_case(scene_with(**{"camera.up": [0, 0, -3]}), "camera.up"), id="up-antiparallel-to-view"),
    pytest.param(render_case(scene_with(**{"camera.up": [0, 0, 0]}), "camera.up"), id="zero-up"),
    pytest.param(render_case(scene_with(**{"camera.look_at": [0, 0, 20000]}), "camera.look_at"), id="look-at-is-position"),
    pytest.param(render_case(scene_with(**{"camera.fov_deg": 0}), "camera.fov_deg"), id="fov-0"),
    pytest.param(render_case(scene_with(**{"camera.fov_deg": 180}), "camera.fov_deg"), id="fov-180"),
    pytest.param(render_case(scene_with(**{"camera.fov_deg": -30}), "camera.fov_deg"), id="fov-negative"),
    pytest.param(render_case(scene_with(**{"camera.fov_deg": "45"}), "camera.fov_deg"), id="fov-string"),
    pytest.param(render_case(scene_with(**{"camera.fov_deg": True}), "camera.fov_deg"), id="fov-bool"),
    pytest.param(render_case(scene_with(**{"camera.width": 0}), "camera.width"), id="json-width-0"),
    pytest.param(render_case(scene_with(**{"camera.width": 2.5}), "camera.width"), id="json-width-fraction"),
    pytest.param(render_case(scene_with(**{"camera.width": "8"}), "camera.width"), id="json-width-string"),
    pytest.param(render_case(scene_with(**{"camera.width": True}), "camera.width"), id="json-width-bool"),
    pytest.param(render_case(scene_with(**{"camera.height": 40000}), "camera.height"), id="json-height-huge"),
    pytest.param(render_case(scene_with_literal("camera.height", "1e400"), "camera.height"), id="json-height-infinite"),
    # -- step counts -----------------------------------------------------------------
    pytest.param(render_case(scene_with(view_steps=0), "view_steps"), id="json-view-steps-0"),
    pytest.param(render_case(scene_with(sun_steps=0), "sun_steps"), id="json-sun-steps-0"),
    pytest.param(render_case(scene_with(view_steps=2.5), "view_steps"), id="json-view-steps-fraction"),
    pytest.param(render_case(scene_with(sun_steps=5000), "sun_steps"), id="json-sun-steps-huge"),
    pytest.param(render_case(scene_with(view_steps="16"), "view_steps"), id="json-view-steps-string"),
    # -- command-line options --------------------------------------------------------
    pytest.param(render_case(GOOD, "camera.width", "--width", "0"), id="width-0"),
    pytest.param(render_case(GOOD, "camera.width", "--width", "100000"), id="width-huge"),
    pytest.param(render_case(GOOD, "camera.height", "--height", "-4"), id="height-negative"),
    pytest.param(render_case(GOOD, "argument --width", "--width", "wide"), id="width-not-a-number"),
    pytest.param(render_case(GOOD, "argument --height", "--height", "2.5"), id="height-fraction"),
    pytest.param(render_case(GOOD, "view_steps", "--view-steps", "0"), id="view-steps-0"),
    pytest.param(render_case(GOOD, "sun_steps", "--sun-steps", "0"), id="sun-steps-0"),
    pytest.param(render_case(GOOD, "quadrature", "--quadrature", "simpson"), id="quadrature-unknown"),
    pytest.param(render_case(scene_with(quadrature="Gauss"), "quadrature"), id="json-quadrature-unknown"),
    pytest.param(render_case(scene_with(quadrature=1), "quadrature"), id="json-quadrature-number"),
    pytest.param(render_case(GOOD, "scattering", "--scattering", "double"), id="scattering-unknown"),
    pytest.param(render_case(scene_with(scattering="Multiple"), "scattering"), id="json-scattering-unknown"),
    pytest.param(render_case(scene_with(**{"atmosphere.surface_albedo": 1.5}), "surface_albedo"),
                 id="json-albedo-above-1"),
    pytest.param(render_case(scene_with(**{"atmosphere.K_O": -1e-4}), "K_O"), id="json-ozone-negative"),
    pytest.param(render_case(scene_with(quadrature="gauss"), "sun_steps", "--backend", "glsl", "--sun-steps", "100"),
                 id="glsl-gauss-sun-steps-too-many"),
    pytest.param(render_case(GOOD, "view_steps", "--view-steps", "99999"), id="view-steps-huge"),
    pytest.param(render_case(GOOD, "argument --exposure", "--exposure", "0"), id="exposure-0"),
    pytest.param(render_case(GOOD, "argument --exposure", "--exposure", "-1"), id="exposure-negative"),
    pytest.param(render_case(GOOD, "argument --exposure", "--exposure", "nan"), id="exposure-nan"),
    pytest.param(render_case(GOOD, "argument --exposure", "--exposure", "inf"), id="exposure-inf"),
    pytest.param(render_case(GOOD, "argument --exposure", "--exposure", "bright"), id="exposure-word"),
    pytest.param(
        Case(["render", "scene.json", "-o", "out.exr", "--colour", "blue"], "unrecognized arguments: --colour", {"scene.json": GOOD}, command=None),
        id="unknown-option",
    ),
    pytest.param(render_case(GOOD, "missing.json", "--atmosphere", "missing.json"), id="atmosphere-file-missing"),
    pytest.param(
        Case(["render", "scene.json", "-o", "out.exr", "--atmosphere", "atm.json"], "g", {"scene.json": GOOD, "atm.json": '{"g": 2}'}),
        id="atmosphere-file-out-of-bounds",
    ),
    pytest.param(
        Case(["render", "scene.json", "-o", "out.exr", "--atmosphere", "atm.json"], "atm.json", {"scene.json": GOOD, "atm.json": "{"}),
        id="atmosphere-file-not-json",
    ),
    pytest.param(
        Case(
            ["render", "scene.json", "-o", "out.exr", "--atmosphere", "atm.json"],
            "camera.position",
            {"scene.json": GOOD, "atm.json": '{"planet_radius": 30000, "atmosphere_radius": 30100}'},
        ),
        id="atmosphere-file-puts-camera-inside",
    ),
    # -- the output ------------------------------------------------------------------
    pytest.param(Case(["render", "scene.json", "-o", "out.bmp"], "--output", {"scene.json": GOOD}, output="out.bmp"), id="unsupported-extension"),
    pytest.param(Case(["render", "scene.json", "-o", "out"], "--output", {"scene.json": GOOD}, output="out"), id="no-extension"),
    pytest.param(Case(["render", "scene.json", "-o", "nowhere/out.exr"], "--output", {"scene.json": GOOD}, output="nowhere"), id="output-folder-missing"),
    pytest.param(
        Case(["render", "scene.json", "-o", "sub"], "--output", {"scene.json": GOOD, "sub/keep.txt": "x"}, output=None),
        id="output-is-a-directory",
    ),
    pytest.param(Case(["render", "scene.json"], "the following arguments are required: -o/--output", {"scene.json": GOOD}), id="output-missing"),
    # -- EXRs as scenes --------------------------------------------------------------
    pytest.param(render_case(_plain_exr, "plain.exr", name="plain.exr"), id="exr-without-scene"),
    pytest.param(render_case("not an image at all", "fake.exr", name="fake.exr"), id="text-named-exr"),
    pytest.param(render_case(b"", "empty.exr", name="empty.exr"), id="empty-exr"),
    pytest.param(render_case(b"v/1\x01" + bytes(64), "junk.exr", name="junk.exr"), id="truncated-exr"),
    pytest.param(render_case(_exr_with_header('{"atmosphere": '), "bad.exr header atmos:scene", name="bad.exr"), id="exr-corrupt-header"),
    pytest.param(render_case(_exr_with_header(scene_with(**{"atmosphere.g": 2})), "g", name="bad.exr"), id="exr-header-out-of-bounds"),
    # -- resources ---------------------------------------------------------------------
    pytest.param(render_case('{"atmosphere": ' + "[" * 100000 + "]" * 100000 + "}", "scene.json"), id="json-nested-100000-deep"),
    pytest.param(render_case(GOOD[:-1] + ', "x": ' + "[" * 65 + "]" * 65 + "}", "scene.json"), id="json-nested-65-deep"),
    pytest.param(render_case(GOOD + " " * (16 << 20), "scene.json"), id="json-over-16-MiB"),
    pytest.param(render_case(_exr_with_header('{"camera": ' + "{" * 1000 + "}" * 1000 + "}"), "bad.exr header atmos:scene",
                             name="bad.exr"), id="exr-header-nested-too-deep"),
    pytest.param(render_case(GOOD, "camera.width", "--width", "32768", "--height", "32768"), id="pixels-beyond-the-limit"),
    pytest.param(render_case(GOOD, "view_steps", "--quadrature", "gauss", "--view-steps", "4096"), id="gauss-view-steps-4096"),
    pytest.param(render_case(GOOD, "view_steps", "--quadrature", "gauss", "--view-steps", "1024"), id="gauss-view-steps-1024"),
    pytest.param(render_case(scene_with(quadrature="gauss", sun_steps=300), "sun_steps"), id="json-gauss-sun-steps-300"),
    # -- valid JSON that float32 cannot render (the renderer's precision) ----------------
    pytest.param(render_case(scene_with(**{"atmosphere.K_R": 1e308}), "K_R"), id="K_R-1e308"),
    pytest.param(render_case(scene_with(**{"atmosphere.sun_intensity": [1e308, 1, 1]}), "sun_intensity"), id="sun-intensity-1e308"),
    pytest.param(render_case(scene_with(**{"atmosphere.wavelengths": [1e-30, 0.55, 0.44]}), "wavelengths"), id="wavelength-1e-30"),
    pytest.param(render_case(scene_with(**{"atmosphere.H_R": 1e-30}), "H_R"), id="H_R-1e-30"),
    pytest.param(render_case(scene_with(**{"camera.position": [0, 0, 1e300]}), "camera.position"), id="position-1e300"),
    pytest.param(render_case(scene_with(**{"camera.look_at": [0, 0, 19999.99997]}), "camera.look_at"), id="look-at-equal-in-float32"),
    # -- atmos fit -------------------------------------------------------------------
    pytest.param(fit_case("view_steps", "--quadrature", "gauss", "--view-steps", "1024"), id="fit-gauss-view-steps-1024"),
    pytest.param(fit_case("scattering", "--scattering", "all"), id="fit-scattering-unknown"),
    pytest.param(fit_case("argument --max-steps", "--max-steps", "-1"), id="fit-max-steps-negative"),
    pytest.param(fit_case("argument --max-steps", "--max-steps", "0"), id="fit-max-steps-0"),
    pytest.param(fit_case("argument --max-steps", "--max-steps", "1e9"), id="fit-max-steps-not-whole"),
    pytest.param(fit_case("argument --max-steps", "--max-steps", "100000"), id="fit-max-steps-huge"),
    pytest.param(fit_case("argument --exposure", "--exposure", "nan", "--report", "rep"), id="fit-exposure-nan"),
    pytest.param(fit_case("argument --exposure", "--exposure", "0"), id="fit-exposure-0"),
    pytest.param(fit_case("argument --exposure", "--exposure", "-inf"), id="fit-exposure-minus-inf"),
    pytest.param(fit_case("--report", "--report", "afile/sub", files={"afile": "not a folder"}), id="fit-report-under-a-file"),
    pytest.param(fit_case("--report", "--report", "afile", files={"afile": "not a folder"}), id="fit-report-is-a-file"),
    pytest.param(fit_case("--output", files={"f.json/keep": "x"}, output="nothing"), id="fit-output-is-a-folder"),
    pytest.param(fit_case("START.JSON", "--initial", "START.JSON"), id="fit-initial-upper-case-json-missing"),
    pytest.param(fit_case("g", "--initial", "START.JSON", files={"START.JSON": '{"g": 2}'}), id="fit-initial-upper-case-json-read"),
    pytest.param(fit_case("g", "--initial", "start", files={"start": '{"preset": "earth", "g": 2}'}), id="fit-initial-file-without-suffix"),
    pytest.param(fit_case("atmosphere", "--initial", "mars"), id="fit-initial-unknown-preset"),
    pytest.param(Case(["fit", "t.exr", "-o", "f.json"], "target", {"t.exr": _target(16, 12)}, output="f.json", command="fit"),
                 id="fit-target-not-the-camera-size"),
    pytest.param(Case(["fit", "t.exr", "-o", "f.json"], "--scene", {"t.exr": _target(scene=False)}, output="f.json", command="fit"),
                 id="fit-target-without-scene"),
    pytest.param(fit_case("--mask", "--mask", "m.exr", files={"m.exr": _target(4, 3, scene=False)}), id="fit-mask-not-the-camera-size"),
    pytest.param(fit_case("--mask", "--mask", "missing.exr"), id="fit-mask-missing"),
    pytest.param(Case(["fit", "t.png", "--scene", "scene.json", "-o", "f.json"], "target", {"t.png": _png, "scene.json": GOOD},
                      output="f.json", command="fit"), id="fit-target-png-wrong-size"),
    pytest.param(fit_case("free", "--free", "K_R,K_R"), id="fit-free-repeated"),
    pytest.param(fit_case("--bound", "--bound", "H_M"), id="fit-bound-without-values"),
    pytest.param(fit_case("--bound", "--bound", "H_M=1"), id="fit-bound-one-value"),
    pytest.param(fit_case("--bound", "--bound", "H_M=a,b"), id="fit-bound-not-numbers"),
    pytest.param(fit_case("--bound", "--bound", "H_M=1,20", "--bound", "H_M=1,30"), id="fit-bound-twice"),
    pytest.param(fit_case("bounds", "--bound", "H_M=20,1"), id="fit-bound-reversed"),
    pytest.param(fit_case("bounds", "--bound", "K_MA=0,1"), id="fit-bound-not-free"),
    pytest.param(fit_case("H_M", "--bound", "H_M=2,20"), id="fit-start-outside-bound"),
    pytest.param(fit_case("--prior", "--prior", "H_M=1.2"), id="fit-prior-one-value"),
    pytest.param(fit_case("loss", "--loss", "tukey"), id="fit-loss-unknown"),
    pytest.param(fit_case("loss_scale", "--loss", "huber", "--loss-scale", "0"), id="fit-loss-scale-0"),
    pytest.param(fit_case("loss_scale", "--loss", "cauchy", "--loss-scale", "nan"), id="fit-loss-scale-nan"),
    pytest.param(fit_case("priors", "--prior", "H_M=1.2,0"), id="fit-prior-sigma-0"),
    pytest.param(fit_case("priors", "--prior", "K_MA=1,1"), id="fit-prior-not-free"),
    pytest.param(Case(["fit", "t.exr", "u.exr", "-o", "f.json", "--quiet"], "target[1]", {"t.exr": _target(), "u.exr": _target(16, 12)},
                      output="f.json", command="fit"), id="fit-second-target-wrong-size"),
    pytest.param(Case(["fit", "t.exr", "u.exr", "-o", "f.json", "--quiet"], "--scene", {"t.exr": _target(), "u.exr": _target(scene=False)},
                      output="f.json", command="fit"), id="fit-second-target-without-scene"),
    # -- atmos export ----------------------------------------------------------------
    pytest.param(export_case('{"g": 2}', "g"), id="export-out-of-bounds"),
    pytest.param(export_case('{"K_R": 1e308}', "K_R", "--baked"), id="export-baked-beyond-float32"),
    pytest.param(Case(["export", "atm.json", "--target", "shadertoy", "-o", "out.glsl"], "sun_intensity",
                      {"atm.json": '{"sun_intensity": [1e39, 1, 1]}'}, output="out.glsl", command="export"),
                 id="export-shadertoy-beyond-float32"),
    pytest.param(export_case("[" * 100 + "]" * 100, "atm.json"), id="export-json-too-deep"),
    pytest.param(Case(["export", "atm.json", "--target", "glsl", "-o", "no/out.glsl"], "--output", {"atm.json": "{}"},
                      output="no", command="export"), id="export-output-folder-missing"),
    # -- demo and usage --------------------------------------------------------------
    pytest.param(
        Case(["demo", "-o", "demo", "--width", "0", "--height", "18"], "camera.width", output="demo", output_is_folder=True, command="demo"),
        id="demo-width-0",
    ),
    pytest.param(
        Case(["demo", "-o", "demo", "--width", "32", "--height", "40000"], "camera.height", output="demo", output_is_folder=True, command="demo"),
        id="demo-height-huge",
    ),
    pytest.param(Case(["demo", "-o", "scene.json"], "--output", {"scene.json": GOOD}, output=None, command="demo"), id="demo-output-is-a-file"),
    pytest.param(Case([], "the following arguments are required: command", output=None, command=None), id="no-command"),
    pytest.param(Case(["paint"], "argument command: invalid choice", output=None, command=None), id="unknown-command"),
    pytest.param(Case(["schema", "--yaml"], "unrecognized arguments: --yaml", output=None, command=None), id="schema-unknown-option"),
]


def _make_files(root: Path, files) -> None:
    for name, content in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if callable(content):
            content(path)
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")


def _snapshot(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as e:  # argparse usage errors
        return e.code


def _check_error(rc, out: str, err: str, case: Case) -> None:
    assert rc == 2, err
    assert out == ""
    assert "Traceback" not in err
    assert err.endswith("\n") and err.count("\n") == 1, f"stderr is not one line: {err!r}"
    prefix = f"atmos {case.command}: error: " if case.command else "atmos: error: "
    assert err.startswith(prefix), err
    assert err[len(prefix) :].startswith(case.field), f"{case.field!r} not named first in {err!r}"


def _prepare(tmp_path: Path, monkeypatch, case: Case) -> None:
    _make_files(tmp_path, case.files)
    monkeypatch.chdir(tmp_path)


@pytest.mark.parametrize("case", CATALOGUE)
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, monkeypatch, capsys, case):
    """Each bad input exits 2 with one stderr line naming the field, creates nothing and clobbers nothing."""
    _prepare(tmp_path, monkeypatch, case)
    before = _snapshot(tmp_path)
    rc = _run(case.argv)
    out, err = capsys.readouterr()
    _check_error(rc, out, err, case)
    assert _snapshot(tmp_path) == before, "files were created or changed"

    # Again with an output already in place: it must survive untouched.
    if case.output is None or not (tmp_path / case.output).parent.is_dir():
        return
    existing = tmp_path / case.output
    if case.output_is_folder:
        existing.mkdir()
        (existing / "space.png").write_bytes(SENTINEL)
    else:
        existing.write_bytes(SENTINEL)
    before = _snapshot(tmp_path)
    rc = _run(case.argv)
    out, err = capsys.readouterr()
    _check_error(rc, out, err, case)
    assert _snapshot(tmp_path) == before, "a pre-existing output was changed"


def test_catalogue_is_large_and_names_distinct_cases():
    """The catalogue holds at least 25 distinct cases."""
    ids = [p.id for p in CATALOGUE]
    assert len(ids) >= 25 and len(set(ids)) == len(ids)


SUBPROCESS_CASES = ["missing-file", "g=1", "width-not-a-number", "exr-without-scene"]


@pytest.fixture(scope="module")
def subprocess_results(tmp_path_factory):
    """Run the SUBPROCESS_CASES as `python -m atmos ...`, all at once (each start imports JAX)."""
    cases = {p.id: p.values[0] for p in CATALOGUE if p.id in SUBPROCESS_CASES}
    running = {}
    for name, case in cases.items():
        root = tmp_path_factory.mktemp(name)
        _make_files(root, case.files)
        process = subprocess.Popen(
            [sys.executable, "-m", "atmos", *case.argv], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        running[name] = (root, _snapshot(root), process)
    results = {}
    for name, (root, before, process) in running.items():
        out, err = process.communicate(timeout=120)
        results[name] = (process.returncode, out, err, before, _snapshot(root))
    return cases, results


@pytest.mark.parametrize("name", SUBPROCESS_CASES)
def test_bad_input_in_a_real_process_has_no_traceback(subprocess_results, name):
    """`python -m atmos` with bad input exits 2 and prints one line, no traceback, in a fresh interpreter."""
    cases, results = subprocess_results
    rc, out, err, before, after = results[name]
    _check_error(rc, out, err, cases[name])
    assert after == before


def test_subprocess_cases_exist():
    """Every case named for the subprocess test is in the catalogue."""
    assert set(SUBPROCESS_CASES) <= {p.id for p in CATALOGUE}


def test_interrupted_render_exits_130_and_writes_nothing(tmp_path, monkeypatch, capsys):
    """Ctrl-C during a render exits 130 with one line and leaves no output file."""
    _prepare(tmp_path, monkeypatch, Case([], "", {"scene.json": GOOD}))

    def interrupted(self, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(Scene, "render", interrupted)
    rc = main(["render", "scene.json", "-o", "out.exr"])
    _, err = capsys.readouterr()
    assert rc == 130 and err == "atmos render: interrupted\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]


def test_a_render_or_fit_larger_than_the_available_memory_is_refused_up_front(tmp_path, monkeypatch, capsys):
    """With 1 MiB of memory available, `atmos render` of a 640×480 scene and `atmos fit` of
    its 64×48 target exit 2 with one line naming camera / target and the estimate: nothing is
    computed and nothing written."""
    import atmos._resources

    def target(path):
        scene = Scene.from_dict(json.loads(scene_with(**{"camera.width": 64, "camera.height": 48})))
        write_image(path, np.full((48, 64, 3), 0.1, np.float32), scene=scene)

    big = scene_with(**{"camera.width": 640, "camera.height": 480})
    _prepare(tmp_path, monkeypatch, Case([], "", {"scene.json": big, "t.exr": target}))
    monkeypatch.setattr(atmos._resources, "available_memory", lambda: 1 << 20)
    before = _snapshot(tmp_path)
    for argv, field in ((["render", "scene.json", "-o", "out.png"], "camera"), (["fit", "t.exr", "-o", "f.json"], "target")):
        rc = _run(argv)
        out, err = capsys.readouterr()
        _check_error(rc, out, err, Case(argv, field, command=argv[0]))
        assert "needs about" in err and "available" in err
    assert _snapshot(tmp_path) == before


# -- happy paths -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """`atmos render scene.json -o out.exr` with size, step and atmosphere overrides."""
    root = tmp_path_factory.mktemp("render")
    (root / "scene.json").write_text(GOOD)
    (root / "atm.json").write_text('{"preset": "earth", "g": 0.5, "K_M": 0.0005}')
    argv = ["render", str(root / "scene.json"), "-o", str(root / "out.exr"), "--width", "24", "--height", "16"]
    argv += ["--view-steps", "6", "--sun-steps", "3", "--atmosphere", str(root / "atm.json"), "--exposure", "4"]
    rc = main(argv)
    return root, rc


def test_render_writes_exr_with_overrides(rendered):
    """The EXR has the requested size and carries the scene with every override applied."""
    root, rc = rendered
    assert rc == 0
    pixels, scene = read_image(root / "out.exr")
    assert pixels.shape == (16, 24, 3) and pixels.dtype == np.float32
    assert np.all(np.isfinite(pixels)) and np.all(pixels >= 0) and pixels.max() > 0
    assert (scene.camera.width, scene.camera.height) == (24, 16)
    assert (scene.view_steps, scene.sun_steps) == (6, 3)
    assert scene.atmosphere.to_dict() == atmos.preset("earth", g=0.5, K_M=0.0005).to_dict()
    original = Scene.from_dict(json.loads(GOOD))
    assert scene.camera.to_dict() | {"width": 8, "height": 6} == original.camera.to_dict()
    assert scene.sun_direction.tolist() == original.sun_direction.tolist()
    assert load_scene(root / "out.exr").to_dict() == scene.to_dict()
    assert sorted(p.name for p in root.iterdir()) == ["atm.json", "out.exr", "scene.json"]


def test_render_from_exr_header_reproduces_the_image(rendered, capsys):
    """`atmos render out.exr -o again.png` re-renders the EXR's scene: the PNG matches the EXR's pixels."""
    root, _ = rendered
    capsys.readouterr()
    assert main(["render", str(root / "out.exr"), "-o", str(root / "again.png")]) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"wrote {root / 'again.png'} (24×16, 6×3 steps") and err == ""
    pixels, _ = read_image(root / "out.exr")
    image = oiio.ImageInput.open(str(root / "again.png"))
    try:
        png = np.asarray(image.read_image(oiio.UINT8)).astype(int)
    finally:
        image.close()
    assert png.shape == (16, 24, 3)
    assert np.max(np.abs(png - encode_srgb(pixels).astype(int))) <= 1


def test_render_from_exr_to_exr_is_reproducible(rendered):
    """Re-rendering an EXR's own scene gives the same radiance and the same scene."""
    root, _ = rendered
    assert main(["render", str(root / "out.exr"), "-o", str(root / "again.exr")]) == 0
    first, scene1 = read_image(root / "out.exr")
    second, scene2 = read_image(root / "again.exr")
    np.testing.assert_allclose(second, first, rtol=1e-5, atol=1e-7)
    assert scene2.to_dict() == scene1.to_dict()


def test_demo_writes_three_scenes(tmp_path, capsys):
    """`atmos demo -o DIR --width 32 --height 18 --no-fit` writes space/ground/sunset as json, exr and png."""
    out_dir = tmp_path / "nested" / "demo"
    assert main(["demo", "-o", str(out_dir), "--width", "32", "--height", "18", "--no-fit"]) == 0
    stdout, _ = capsys.readouterr()
    names = ("space", "ground", "sunset")
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(f"{n}.{ext}" for n in names for ext in ("json", "exr", "png"))
    for name in names:
        assert name in stdout
        from_json = load_scene(out_dir / f"{name}.json")
        pixels, from_exr = read_image(out_dir / f"{name}.exr")
        assert from_exr.to_dict() == from_json.to_dict()
        assert (from_json.camera.width, from_json.camera.height) == (32, 18)
        assert pixels.shape == (18, 32, 3) and np.all(np.isfinite(pixels)) and pixels.max() > 0
        png, _ = read_image(out_dir / f"{name}.png")
        assert png.shape == (18, 32, 3)


def test_version_flag(capsys):
    """`atmos --version` prints the package version and exits 0."""
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"atmos {atmos.__version__}"
