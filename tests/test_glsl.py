"""GLSL generated from the schema: validation, schema-driven uniforms, headless parity with JAX, CLI."""

from __future__ import annotations

import dataclasses
import functools
import json
import re
import subprocess
import sys
from pathlib import Path
from unittest import mock

import jax
import numpy as np
import pytest
from conftest import realtime_tables, require_gl, require_tool

import atmos
import atmos._render
from atmos import _glsl, _schema
from atmos._app._cli import main
from atmos._camera import camera_rays
from atmos._glsl import TARGETS, generate_shader, shadertoy_harness, uniform_names, with_defines

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data_synthetic"
DOCS = ROOT / "docs" / "glsl.md"
# One image size for every render here, one tile size and one device for the JAX renders: every
# scene's rays then go in tiles of TILE rays (the fewest rays that meet the atmosphere in any of
# these views at 96 x 54 is 1264, padded to 2048) on the first CPU device, and each combination
# of physics, quadrature and scattering compiles once (XLA compiles a program per tile shape and
# per device, 2-5 s each; the renders themselves cost little).
WIDTH, HEIGHT = 96, 54
TILE = 2048
RELATIVE_P99 = 1e-4
NEW_PHYSICS_P99 = 1e-3
#: A spectral aerosol with two phase lobes (Mie ∝ (λ/0.55 µm)^−1.3, a backward lobe of weight 0.2 beside the forward
#: one): the shaders' pow() for the Ångström factor and their mie_phase() against JAX's.
AEROSOL = {"angstrom_exponent": 1.3, "g2": -0.45, "g2_weight": 0.2}


# -- helpers ---------------------------------------------------------------------------------


def validate(tmp_path: Path, source: str, name: str = "shader") -> None:
    """Run ``glslangValidator -S frag`` on ``source`` (written to a .frag file); fail with its log."""
    exe = require_tool("glslangValidator", "validates the generated GLSL (Debian package glslang-tools)")
    path = tmp_path / f"{name}.frag"
    path.write_text(source, encoding="utf-8")
    result = subprocess.run([exe, "-S", "frag", str(path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, f"{name} does not validate:\n{result.stdout}\n{result.stderr}"


def declared_uniforms(source: str) -> list[str]:
    """Names of the uniforms a shader declares outside ``#ifdef`` blocks, in order."""
    names, depth = [], 0
    for line in source.splitlines():
        stripped = line.strip()
        if stripped.startswith("#if"):
            depth += 1
        elif stripped.startswith("#endif"):
            depth -= 1
        elif depth == 0:
            match = re.match(r"uniform\s+\w+\s+(\w+)\s*;", stripped)
            if match:
                names.append(match.group(1))
    return names


def relative_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per non-black pixel, max_c |a_c − b_c| / max(max_c b_c, floor), floor = 1e-6 · max radiance of ``b``."""
    floor = 1e-6 * float(b.max())
    difference = np.abs(a - b).max(axis=-1) / np.maximum(b.max(axis=-1), floor)
    non_black = np.maximum(a.max(axis=-1), b.max(axis=-1)) > 0
    return difference[non_black]


@functools.cache
def scenes() -> dict[str, atmos.Scene]:
    """Every scene rendered here, at WIDTH × HEIGHT with 16×8 steps: the single-scattering parity views (the
    first six, then earth's space and ground views with AEROSOL's aerosol), the earth_full space and ground views
    (absorption, a lit ground; the ground's also with AEROSOL) and the CLI's oneil scene."""

    def synthetic(name):
        scene = atmos.load_scene(DATA / f"{name}.scene.json")
        return scene.replace(camera=scene.camera.resized(WIDTH, HEIGHT))

    full = atmos.preset("earth_full")
    return {
        "space": atmos.example_scene("space", width=WIDTH, height=HEIGHT),
        "ground": atmos.example_scene("ground", width=WIDTH, height=HEIGHT),
        "sunset": atmos.example_scene("sunset", width=WIDTH, height=HEIGHT),
        "twilight_from_space": synthetic("terminator_dusk"),
        "oneil_space": atmos.example_scene("space", width=WIDTH, height=HEIGHT, atmosphere=atmos.preset("oneil")),
        "mars_thin": synthetic("mars_thin"),
        "aerosol_space": atmos.example_scene("space", width=WIDTH, height=HEIGHT, atmosphere=atmos.preset("earth", **AEROSOL)),
        "aerosol_ground": atmos.example_scene("ground", width=WIDTH, height=HEIGHT,
                                              atmosphere=atmos.preset("earth", **AEROSOL)),
        "full_aerosol_ground": atmos.example_scene("ground", width=WIDTH, height=HEIGHT,
                                                   atmosphere=atmos.preset("earth_full", **AEROSOL)),
        "full_space": atmos.example_scene("space", width=WIDTH, height=HEIGHT, atmosphere=full),
        "full_ground": atmos.example_scene("ground", width=WIDTH, height=HEIGHT, atmosphere=full),
        "oneil_cli": synthetic("oneil"),
        # The other projections (docs/cameras.md): an all-sky fisheye on the ground (the image circle, 54 pixels
        # across, then black) and an equirectangular environment map from 1 km up, the sun low in the east.
        "fisheye_sky": atmos.Scene(
            atmosphere=atmos.preset("earth"), sun_direction=[0.8, 0.1, 0.3],
            camera=atmos.Camera([0, 0, 6360.01], [0, 0, 6370.0], up=[0, 1, 0], fov_deg=180, width=WIDTH, height=HEIGHT,
                                projection="fisheye")),
        "equirect_env": atmos.Scene(
            atmosphere=atmos.preset("earth"), sun_direction=[0.8, 0.1, 0.3],
            camera=atmos.Camera([0, 0, 6361.0], [0, 1000.0, 6361.0], up=[0, 0, 1], width=WIDTH, height=HEIGHT,
                                projection="equirectangular")),
    }


PARITY_SCENES = ("space", "ground", "sunset", "twilight_from_space", "oneil_space", "mars_thin", "aerosol_space",
                 "aerosol_ground")


@pytest.fixture(scope="module")
def gl():
    """The headless GL backend (skips the test where EGL cannot make a context; fails in CI)."""
    return require_gl()


@pytest.fixture(scope="module")
def jax_reference():
    """``reference(name, quadrature, scattering)``: JAX float32 (radiance, transmittance) of ``scenes()[name]``,
    rendered once per module (on one device, in tiles of TILE rays) and shared by every test that compares with it."""
    cache = {}

    def reference(name, quadrature="midpoint", scattering="single"):
        key = (name, quadrature, scattering)
        if key not in cache:
            scene = scenes()[name].replace(quadrature=quadrature, scattering=scattering)
            with mock.patch.object(atmos._render, "render_devices", lambda: jax.devices()[:1]), realtime_tables():
                cache[key] = tuple(np.asarray(x) for x in scene.render(return_transmittance=True, tile_size=TILE))
        return cache[key]

    return reference


def same_rays(gl, name, quadrature="midpoint", scattering="single", **kwargs):
    """The GLSL render (radiance, transmittance) of ``scenes()[name]`` fed JAX's own rays."""
    scene = scenes()[name].replace(quadrature=quadrature, scattering=scattering)
    directions = np.asarray(camera_rays(scene.camera)[1])
    return gl.render_scene_glsl(scene, directions=directions, return_transmittance=True, **kwargs)


def p99_and_max(got: np.ndarray, expected: np.ndarray) -> tuple[float, float]:
    """The 99th percentile and the maximum of relative_difference over the non-black pixels (at least 5 % of them)."""
    rel = relative_difference(got, expected)
    assert rel.size > 0.05 * WIDTH * HEIGHT
    return float(np.percentile(rel, 99)), float(rel.max())


# -- generation and validation -----------------------------------------------------------------


@pytest.mark.parametrize("baked", [False, True], ids=["uniforms", "baked"])
@pytest.mark.parametrize("target", TARGETS)
def test_every_target_validates_with_glslang(tmp_path, target, baked):
    """Each target's shader (Shadertoy's inside a #version 300 es harness) passes glslangValidator."""
    source = generate_shader(target, atmos.preset("oneil"), baked=baked)
    if target == "shadertoy":
        assert not source.lstrip().startswith("#version")
        source = shadertoy_harness(source)
    validate(tmp_path, source, f"{target}_{'baked' if baked else 'uniforms'}")


@pytest.mark.parametrize("target", ["glsl", "webgl"])
def test_ray_texture_variant_validates(tmp_path, target):
    """With ATMOS_RAY_TEXTURE defined, the glsl and webgl shaders still validate."""
    validate(tmp_path, with_defines(generate_shader(target), "ATMOS_RAY_TEXTURE"), f"{target}_rays")


def test_exact_fma_variant_validates(tmp_path):
    """The parity build (ATMOS_EXACT_FMA with GL_ARB_gpu_shader_fp64, ray texture) validates."""
    source = with_defines(generate_shader("glsl"), "ATMOS_RAY_TEXTURE", "ATMOS_EXACT_FMA", extensions=("GL_ARB_gpu_shader_fp64",))
    validate(tmp_path, source, "glsl_exact_fma")


def test_targets_have_their_headers():
    """glsl starts with #version 330 core, webgl with #version 300 es and highp precision, shadertoy with neither."""
    assert generate_shader("glsl").startswith("#version 330 core\n")
    webgl = generate_shader("webgl")
    assert webgl.startswith("#version 300 es\n") and "precision highp float;" in webgl
    shadertoy = generate_shader("shadertoy")
    assert not re.search(r"^\s*(#version|precision)\b", shadertoy, re.M)
    assert "void mainImage(out vec4 fragColor, in vec2 fragCoord)" in shadertoy and "iTime" in shadertoy


def test_uniforms_are_one_per_schema_row_then_the_camera():
    """The glsl shader declares u_<key> (float or vec3) for every schema row in order, then the camera uniforms."""
    source = generate_shader("glsl")
    for p in _schema.PARAMETERS:
        kind = "float" if p.shape == () else "vec3"
        assert re.search(rf"^uniform {kind} u_{p.key};", source, re.M), p.key
    expected = [f"u_{p.key}" for p in _schema.PARAMETERS] + [name for _, name, _ in _glsl.CAMERA_UNIFORMS]
    assert declared_uniforms(source) == expected == uniform_names("glsl")
    assert declared_uniforms(generate_shader("webgl")) == expected


def test_baked_exports_hold_the_float32_values_as_constants():
    """Baked shaders have no parameter uniforms and one const c_<key> per row equal to float32(value)."""
    atmosphere = atmos.load_atmosphere(DATA / "mars_thin.truth.json")
    for target in TARGETS:
        source = generate_shader(target, atmosphere, baked=True)
        assert not any(name.startswith("u_") and name[2:] in _schema.PARAMETER_KEYS for name in declared_uniforms(source))
        for p in _schema.PARAMETERS:
            match = re.search(rf"^const (float|vec3) c_{p.key} = (.+?);", source, re.M)
            assert match, (target, p.key)
            text = match.group(2)
            values = [float(v) for v in re.findall(r"[-+0-9.e]+", text.removeprefix("vec3"))]
            expected = np.asarray(getattr(atmosphere, p.key), np.float32).reshape(-1)
            assert np.array_equal(np.asarray(values, np.float32), expected), (target, p.key, text)
    assert declared_uniforms(generate_shader("shadertoy", atmosphere)) == []


def test_uniform_comments_carry_the_exported_values():
    """Uniform exports keep the file's values as the defaults in the comments."""
    atmosphere = atmos.preset("earth", g=0.8125, H_M=1.375)
    source = generate_shader("glsl", atmosphere)
    assert re.search(r"^uniform float u_g;  // default 0\.8125\b", source, re.M)
    assert re.search(r"^uniform float u_H_M;  // default 1\.375 km\b", source, re.M)
    assert "default 0.76" in generate_shader("glsl")  # the schema default without an atmosphere


def test_shaders_are_ascii():
    """Every generated shader is plain ASCII (WebGL compilers reject anything else, even in comments), and the schema's
    units and descriptions are transliterated rather than lost ('?' for a character without an ASCII form)."""
    for target in TARGETS:
        generate_shader(target).encode("ascii")
    block = generate_shader("glsl").split("struct AtmosphereParameters {", 1)[1].split("};", 1)[0]
    assert "?" not in block
    assert "Angstrom exponent alpha of the aerosol: Mie scattering and absorption ~ (lambda/0.55 um)^-alpha" in block


def test_unknown_target_is_an_input_error():
    """generate_shader names the known targets when given an unknown one."""
    with pytest.raises(atmos.InputError, match="unknown target 'hlsl'.*glsl, webgl, shadertoy"):
        generate_shader("hlsl")


def test_an_extra_schema_row_becomes_a_uniform_without_touching_the_generator(monkeypatch, tmp_path):
    """Adding a row to atmos._schema.PARAMETERS adds its uniform, struct member and constant to the shaders."""
    extra = dataclasses.replace(_schema.parameter("H_M"), key="H_O", default=25.0, description="ozone scale height")
    extra_rgb = dataclasses.replace(_schema.parameter("surface_color"), key="ozone_absorption", default=(0.1, 0.2, 0.3))
    monkeypatch.setattr(_schema, "PARAMETERS", _schema.PARAMETERS + (extra, extra_rgb))
    source = generate_shader("glsl")
    assert "uniform float u_H_O;  // default 25 km" in source and "uniform vec3 u_ozone_absorption;" in source
    assert "  float H_O;" in source and "  atmosphere.ozone_absorption = u_ozone_absorption;" in source
    assert uniform_names("glsl")[len(_schema.PARAMETERS) - 2 : len(_schema.PARAMETERS)] == ["u_H_O", "u_ozone_absorption"]
    assert "const vec3 c_ozone_absorption = vec3(0.1, 0.2, 0.3);" in generate_shader("shadertoy")
    assert "`u_H_O`" in _glsl.markdown_uniforms()
    validate(tmp_path, source, "extra_row")


def test_docs_list_exactly_the_generated_uniforms():
    """docs/glsl.md's uniform table is markdown_uniforms() and names exactly the glsl target's uniforms."""
    text = DOCS.read_text(encoding="utf-8")
    block = text.split("<!-- uniforms:start -->\n", 1)[1].split("\n<!-- uniforms:end -->", 1)[0]
    assert block == _glsl.markdown_uniforms()
    listed = re.findall(r"^\| `(u_\w+)`", block, re.M)
    assert listed == uniform_names("glsl") == declared_uniforms(generate_shader("glsl"))


def test_atmos_works_without_moderngl(tmp_path):
    """With moderngl unimportable, atmos imports, generates shaders, and the GL backend is a clean InputError."""
    code = (
        "import sys; sys.modules['moderngl'] = None\n"
        "import atmos, atmos._gl as gl\n"
        "assert atmos.generate_shader('webgl').startswith('#version 300 es')\n"
        "try:\n    gl.gl_context()\nexcept atmos.InputError as e:\n    print('refused:', e)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "refused: --backend glsl: needs moderngl" in result.stdout


# -- headless rendering: parity with JAX -------------------------------------------------------


@pytest.mark.parametrize("quadrature", atmos.QUADRATURES)
@pytest.mark.parametrize("name", PARITY_SCENES)
def test_glsl_matches_jax_on_the_same_rays(gl, jax_reference, name, quadrature):
    """Fed the JAX rays, the GLSL shader's radiance (either quadrature; the gauss nodes by Newton's method in the shader,
    from numpy in Python) has p99 relative difference ≤ 1e-4 over non-black pixels, where per pixel
    rel = max_c |a − b| / max(max_c b, floor), floor = 1e-6 · max radiance; transmittance agrees to 1e-4."""
    radiance, transmittance = jax_reference(name, quadrature)
    got, got_transmittance = same_rays(gl, name, quadrature)
    assert got.shape == radiance.shape == (HEIGHT, WIDTH, 3) and got.dtype == np.float32
    p99, worst = p99_and_max(got, radiance)
    trans_difference = np.abs(got_transmittance - transmittance).max(axis=-1)
    print(f"{name} {quadrature}: p99 {p99:.2e}, max {worst:.2e}, |ΔT| max {trans_difference.max():.2e}")
    assert p99 <= RELATIVE_P99
    assert np.percentile(trans_difference, 99.9) <= 1e-4 and trans_difference.max() <= 1e-3


@pytest.mark.parametrize("name", ["space", "oneil_space", "mars_thin"])
def test_rays_computed_in_the_shader_match_camera_rays(gl, jax_reference, name):
    """From space, the shader's own camera rays (row 0 at the top) give JAX's image to p99 ≤ 1e-3 and the same transmittance."""
    radiance, transmittance = jax_reference(name)
    got, got_transmittance = gl.render_scene_glsl(scenes()[name], return_transmittance=True)
    assert np.percentile(relative_difference(got, radiance), 99) <= 1e-3
    assert np.percentile(np.abs(got_transmittance - transmittance), 99.9) <= 1e-3
    assert np.array_equal(got_transmittance == 0, transmittance == 0)  # the same pixels hit the planet


#: Each projection at fields of view it accepts (a pinhole's is below 180°).
CAMERA_FOVS = [(projection, fov) for projection in atmos.PROJECTIONS for fov in (60.0, 180.0, 330.0)
               if not (projection == "pinhole" and fov >= 180)]


@pytest.mark.parametrize(("projection", "fov_deg"), CAMERA_FOVS)
def test_shader_camera_rays_match_camera_rays(gl, projection, fov_deg):
    """The shader's own rays (ATMOS_CAMERA_RAYS) for each projection equal atmos.camera_rays to 1e-5 (float32 sin/cos
    and rounding: measured ≤ 6e-7) and its mask of ray pixels is atmos.pixel_mask exactly, on an odd×even image with a
    tilted up vector (a wrong row order, axis or longitude origin would fail it)."""
    camera = atmos.Camera([0, 0, 6361.0], [300.0, 900.0, 6400.0], up=[0.1, 0.2, 1.0], fov_deg=fov_deg, width=97,
                          height=54, projection=projection)
    directions, mask = gl.glsl_camera_rays(camera)
    expected = np.asarray(camera_rays(camera)[1])
    assert np.abs(directions - expected).max() <= 1e-5
    assert np.array_equal(mask, atmos.pixel_mask(camera))
    assert (projection == "fisheye") == (not mask.all())


@pytest.mark.parametrize("name", ["fisheye_sky", "equirect_env"])
def test_fisheye_and_equirectangular_renders_match_jax(gl, jax_reference, name):
    """A fisheye all-sky view and an equirectangular environment map, with the rays computed in the shader, give JAX's
    image to p99 ≤ 1e-3 and its transmittance; outside the fisheye's circle both are black with transmittance 0."""
    radiance, transmittance = jax_reference(name)
    got, got_transmittance = gl.render_scene_glsl(scenes()[name], return_transmittance=True)
    p99, worst = p99_and_max(got, radiance)
    print(f"{name}: p99 {p99:.2e}, max {worst:.2e}")
    assert p99 <= 1e-3
    assert np.percentile(np.abs(got_transmittance - transmittance), 99.9) <= 1e-3
    mask = atmos.pixel_mask(scenes()[name].camera)
    assert np.all(got[~mask] == 0) and np.all(got_transmittance[~mask] == 0)
    assert np.all(radiance[~mask] == 0) and np.all(transmittance[~mask] == 0)
    assert np.all(got[mask].max(axis=-1) > 0)


def test_webgl_target_computes_what_the_glsl_target_does(gl):
    """The #version 300 es shader renders the same image as the 330 core one (same code, same compiler)."""
    scene = scenes()["oneil_space"]
    glsl = gl.render_scene_glsl(scene, target="glsl", exact_fma=False)
    webgl = gl.render_scene_glsl(scene, target="webgl")
    assert np.max(relative_difference(webgl, glsl)) <= 1e-6


@pytest.mark.parametrize("name", ["space", "twilight_from_space", "ground"])
def test_terms_compiled_out_change_no_bit(gl, monkeypatch, name):
    """An atmosphere without ozone, with a grey aerosol of one lobe is drawn by programs with ATMOS_OZONE 0,
    ATMOS_SPECTRAL_AEROSOL 0 and ATMOS_TWO_LOBES 0 (shader_physics): the direct gauss march and both tables-mode
    draws give the image, and its transmittance, that the programs with every term compiled in give, to the bit
    (the terms left out multiply 0, or are 1). An atmosphere with any of the terms keeps it."""
    from atmos._gl import _render

    scene = scenes()[name].replace(quadrature="gauss")
    lean_physics = ("ATMOS_OZONE 0", "ATMOS_SPECTRAL_AEROSOL 0", "ATMOS_TWO_LOBES 0")
    assert gl.shader_physics(scene.atmosphere) == lean_physics
    assert gl.shader_physics(atmos.preset("earth_full")) == ("ATMOS_OZONE 1", *lean_physics[1:])
    assert gl.shader_physics(atmos.preset("earth", angstrom_exponent=1.3))[1] == "ATMOS_SPECTRAL_AEROSOL 1"
    assert gl.shader_physics(atmos.preset("earth", g2_weight=0.2))[2] == "ATMOS_TWO_LOBES 1"
    full_physics = tuple(define[:-1] + "1" for define in lean_physics)
    for kwargs in ({"mode": "direct"}, {"mode": "tables"}, {"mode": "tables", "split_draws": False}):
        lean = gl.render_scene_glsl(scene, return_transmittance=True, **kwargs)
        with monkeypatch.context() as patch:
            patch.setattr(_render, "shader_physics", lambda atmosphere: full_physics)
            full = gl.render_scene_glsl(scene, return_transmittance=True, **kwargs)
        assert np.array_equal(lean[0], full[0]) and np.array_equal(lean[1], full[1]), kwargs


def test_exact_fma_is_what_brings_the_space_view_to_parity(gl, jax_reference):
    """Without fused multiply-adds llvmpipe's space view differs from XLA's more than with them (and they agree otherwise)."""
    radiance, _ = jax_reference("space")
    fused = np.percentile(relative_difference(same_rays(gl, "space")[0], radiance), 99)
    plain = np.percentile(relative_difference(same_rays(gl, "space", exact_fma=False)[0], radiance), 99)
    print(f"space p99: exact FMA {fused:.2e}, plain {plain:.2e}")
    assert fused < plain <= 1e-3


def test_shadertoy_export_renders_the_space_view_at_time_zero(gl, jax_reference):
    """The Shadertoy shader at iTime 0 is the space view's sRGB image to 1/255; later the camera has moved."""
    from atmos._image import encode_srgb

    source = generate_shader("shadertoy", atmos.preset("oneil"))
    expected = encode_srgb(jax_reference("oneil_space")[0]).astype(np.float64)  # the same view, 16×8 steps
    frame = gl.render_shadertoy(source, WIDTH, HEIGHT, time=0.0)
    assert np.all(frame[..., 3] == 1.0)
    assert np.abs(np.round(frame[..., :3] * 255.0) - expected).max() <= 1.0
    later = gl.render_shadertoy(source, WIDTH, HEIGHT, time=10.0)
    assert np.abs(later[..., :3] - frame[..., :3]).max() > 0.1


def test_gl_backend_refuses_steps_beyond_its_loop_bounds(gl):
    """More view steps than MAX_VIEW_STEPS is a SceneError naming view_steps."""
    scene = atmos.example_scene("space", width=8, height=8)
    with pytest.raises(atmos.SceneError, match="view_steps.*at most 512"):
        gl.render_scene_glsl(scene, view_steps=513)


# -- command line --------------------------------------------------------------------------------


def test_cli_export_writes_each_target(tmp_path, capsys):
    """atmos export writes glsl/webgl (uniforms or --baked) and shadertoy shaders from a scene, a fit result or bare parameters."""
    fit_result = tmp_path / "fitted.json"
    fitted = atmos.preset("earth", g=0.8125)
    fit_result.write_text(json.dumps({"atmosphere": fitted.to_dict(), "fit": {"success": True}}), encoding="utf-8")
    sources = {"scene": DATA / "mars_thin.scene.json", "fit": fit_result, "bare": DATA / "oneil.truth.json"}
    for label, source in sources.items():
        for target, baked in (("glsl", False), ("glsl", True), ("webgl", False), ("webgl", True), ("shadertoy", False)):
            out = tmp_path / f"{label}_{target}_{baked}.frag"
            argv = ["export", str(source), "--target", target, "-o", str(out)] + (["--baked"] if baked else [])
            assert main(argv) == 0
            assert f"wrote {out}" in capsys.readouterr().out
            assert out.read_text(encoding="utf-8") == generate_shader(target, atmos.load_atmosphere(source), baked=baked)
    text = (tmp_path / "fit_glsl_False.frag").read_text(encoding="utf-8")
    assert "uniform float u_g;  // default 0.8125" in text
    assert "const float c_g = 0.8125;" in (tmp_path / "fit_webgl_True.frag").read_text(encoding="utf-8")


def test_cli_export_bad_target_is_one_line_exit_2(tmp_path, capsys):
    """An unknown --target exits 2 with one line naming the known targets and writes nothing."""
    out = tmp_path / "shader.frag"
    assert main(["export", str(DATA / "oneil.truth.json"), "--target", "hlsl", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "atmos export: error: --target: unknown target 'hlsl'" in err and "shadertoy" in err
    assert not out.exists()


def test_cli_export_bad_input_writes_nothing(tmp_path, capsys):
    """A missing input file or output folder is one line, exit 2, no file."""
    assert main(["export", str(tmp_path / "missing.json"), "--target", "glsl", "-o", str(tmp_path / "a.frag")]) == 2
    assert main(["export", str(DATA / "oneil.truth.json"), "--target", "glsl", "-o", str(tmp_path / "no" / "a.frag")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "file does not exist" in err[0] and "does not exist" in err[1]
    assert list(tmp_path.iterdir()) == []


def test_cli_render_backend_glsl_with_multiple_scattering_writes_jaxs_image(gl, jax_reference, tmp_path, capsys):
    """atmos render --backend glsl --scattering multiple writes an EXR with that scene in its header whose image matches
    JAX's multiple-scattering render to p99 ≤ 1e-3 (so render_scene_glsl follows the scene's scattering)."""
    scene = scenes()["oneil_cli"]
    scene_path, out = tmp_path / "oneil.scene.json", tmp_path / "glsl.exr"
    scene_path.write_text(json.dumps(scene.to_dict()), encoding="utf-8")
    assert main(["render", str(scene_path), "-o", str(out), "--backend", "glsl", "--scattering", "multiple"]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    image, written = atmos.read_image(out)
    assert written.to_dict() == scene.replace(scattering="multiple").to_dict()
    expected, _ = jax_reference("oneil_cli", scattering="multiple")
    single, _ = jax_reference("oneil_cli")
    assert image.shape == expected.shape == (HEIGHT, WIDTH, 3)
    p99, worst = p99_and_max(image, expected)
    print(f"CLI oneil multiple: p99 {p99:.2e}, max {worst:.2e}")
    assert p99 <= NEW_PHYSICS_P99
    assert np.percentile(relative_difference(image, single), 99) > 10 * NEW_PHYSICS_P99  # it is not the single image


# -- absorption, the lit ground and multiple scattering ---------------------------------------


@pytest.mark.parametrize("target", ["glsl", "webgl"])
def test_table_passes_and_the_multiple_variant_validate(tmp_path, target):
    """Each table pass and the main shader with ATMOS_SCATTERING 1 (either quadrature) pass glslangValidator."""
    for name in _glsl.TABLE_PASSES:
        validate(tmp_path, _glsl.generate_table_shader(name, target), f"{target}_{name}_pass")
    for quadrature in (0, 1):
        source = with_defines(generate_shader(target), "ATMOS_SCATTERING 1", f"ATMOS_QUADRATURE {quadrature}")
        validate(tmp_path, source, f"{target}_multiple_{quadrature}")


def test_table_sizes_are_generated_from_the_integrators():
    """The shader's table-size and direction-rule defines are REALTIME_TABLE_SIZES' (a change there must reach the GLSL),
    whose degree and orders are the ones tables.glsl implements: degree 2 (six moments), the second order alone."""
    import math

    from atmos._integrator import REALTIME_TABLE_SIZES
    from atmos._integrator._multiple import _PHASE_NODES, HARMONICS

    source = generate_shader("glsl")
    sizes = REALTIME_TABLE_SIZES
    assert (sizes.degree, sizes.orders, len(HARMONICS)) == (2, 1, 6)
    for name, value in (("TRANSMITTANCE_WIDTH", sizes.transmittance[0]), ("TRANSMITTANCE_HEIGHT", sizes.transmittance[1]),
                        ("MULTIPLE_WIDTH", sizes.multiple[0]), ("MULTIPLE_HEIGHT", sizes.multiple[1]),
                        ("MULTIPLE_MOMENTS", len(HARMONICS)), ("MIE_PHASE_NODES", _PHASE_NODES),
                        ("IRRADIANCE_SIZE", sizes.multiple[1]), ("MS_GROUND_DIRECTIONS", sizes.ground_directions),
                        ("MS_SKY_DIRECTIONS", sizes.sky_directions), ("MS_AZIMUTHS", sizes.azimuths),
                        ("MS_STEPS", sizes.steps), ("MS_AZIMUTH_STEP", _glsl.float_literal(math.pi / sizes.azimuths))):
        assert re.search(rf"^#define {name} {re.escape(str(value))}$", source, re.M), name


def test_the_librarys_fallback_table_defines_are_the_generated_ones():
    """atmos/glsl/atmosphere.glsl's own #define block (for a reader compiling the library alone) matches what
    _glsl generates, so that a changed TableSizes (or the schema's Mie reference wavelength, 0.55 µm) cannot leave the
    file's comments and fallbacks behind."""
    from atmos._glsl._parameters import _medium_defines

    library = _glsl.library_source()
    assert _medium_defines() == f"#define MIE_REFERENCE_WAVELENGTH {_glsl.float_literal(_schema.MIE_REFERENCE_WAVELENGTH)}\n"
    for line in (_glsl._table_defines() + _medium_defines()).splitlines():
        assert re.search(rf"^{re.escape(line)}$", library, re.M), line
        assert line in generate_shader("glsl"), line


@pytest.fixture(scope="module")
def table_pair():
    """The JAX float32 real-time tables (REALTIME_TABLE_SIZES) of earth_full, earth and earth_full with AEROSOL's
    aerosol (every field: transmittance, mie_moments, multiple, irradiance), and the atmospheres, computed once."""
    from atmos.internal import REALTIME_TABLE_SIZES, Medium, atmosphere_tables

    pairs = {}
    for name in ("earth_full", "earth", "earth_full_aerosol"):
        atmosphere = atmos.preset(name.removesuffix("_aerosol"), **(AEROSOL if name.endswith("_aerosol") else {}))
        reference = atmosphere_tables(Medium.of(atmosphere), REALTIME_TABLE_SIZES)
        pairs[name] = ({k: np.asarray(getattr(reference, k)) for k in _glsl.TABLE_PASSES}, atmosphere)
    return pairs


@pytest.mark.parametrize("preset", ["earth_full", "earth", "earth_full_aerosol"])
def test_table_texels_match_atmosphere_tables(gl, table_pair, preset):
    """Every texel of the four GLSL table passes equals JAX's to 1e-4 relative (floor 1e-6 of the table's largest value):
    they mirror transmittance_table, mie_moments, _second_order_texel (six moments, over 1 − f_ms) and _irradiance_texel (the sun columns on
    x_μs, crowded about the terminator) formula for formula, with a grey one-lobe aerosol and with AEROSOL's (the
    Ångström factor in every Mie coefficient, the two lobes in the phase and its moments). A moment of degree ≥ 1 is a sum of signed terms that can
    cancel (Ψ_10 with the sun at the zenith: sky above against ground below), so its 1e-4 is of the larger of itself
    and the same texel's Ψ_00, the light arriving there: float32 leaves it ~1e-5 of Ψ_00 off."""
    reference, atmosphere = table_pair[preset]
    times = []
    got = gl.glsl_tables(atmosphere, times=times)
    print(f"{preset} pass times [s]: " + ", ".join(f"{n} {t:.3f}" for n, t in zip(_glsl.TABLE_PASSES, times)))
    for name in _glsl.TABLE_PASSES:
        expected = reference[name]
        assert got[name].shape == expected.shape, name
        error = np.abs(got[name] - expected)
        scale = np.abs(expected)
        if name == "multiple":
            scale = np.maximum(scale, scale[:, :, :1])  # (n_h, n_μs, 6, 3): at least |Ψ_00|
        allowed = 1e-4 * scale + 1e-6 * np.abs(expected).max()
        print(f"  {name}: max |Δ|/allowed {float((error / allowed).max()):.2f}")
        assert np.all(error <= allowed), name


# earth_full's single scattering is inside these images (the multiple variant adds to it); earth's (non-absorbing,
# black ground) single scattering is test_glsl_matches_jax's and its multiple scattering the CLI test's.
@pytest.mark.parametrize("quadrature", atmos.QUADRATURES)
@pytest.mark.parametrize("name", ["full_space", "full_ground", "full_aerosol_ground"])
def test_absorption_lit_ground_and_multiple_scattering_match_jax(gl, jax_reference, name, quadrature):
    """On earth_full's space view (lit ground, limb) and ground view (sky, horizon, lit ground below; also with
    AEROSOL's spectral, two-lobe aerosol), the shader with absorption, a lit ground and the table passes has p99
    relative difference ≤ 1e-3 from JAX float32 on the same rays."""
    expected, expected_T = jax_reference(name, quadrature, "multiple")
    got, got_T = same_rays(gl, name, quadrature, "multiple")
    p99, worst = p99_and_max(got, expected)
    print(f"{name} {quadrature} multiple: p99 {p99:.2e}, max {worst:.2e}")
    assert p99 <= NEW_PHYSICS_P99
    assert np.percentile(np.abs(got_T - expected_T).max(axis=-1), 99.9) <= 1e-4


def test_the_aerosols_uniforms_change_the_image(gl, jax_reference):
    """The Ångström exponent and the second lobe reach the image: AEROSOL's earth ground view differs from earth's by far
    more than the parity tolerance (so test_glsl_matches_jax's aerosol scenes would catch a shader that ignored
    u_angstrom_exponent, u_g2 or u_g2_weight), and so does each term alone."""
    scene = scenes()["aerosol_ground"]
    grey = scene.replace(atmosphere=scene.atmosphere.replace(angstrom_exponent=0.0, g2_weight=0.0))
    got, expected_grey = gl.render_scene_glsl(scene), jax_reference("ground")[0]
    assert np.percentile(relative_difference(got, expected_grey), 99) > 100 * RELATIVE_P99
    assert np.array_equal(gl.render_scene_glsl(grey), gl.render_scene_glsl(scenes()["ground"]))
    for change in ({"angstrom_exponent": 0.0}, {"g2_weight": 0.0}):
        one = gl.render_scene_glsl(scene.replace(atmosphere=scene.atmosphere.replace(**change)))
        assert np.percentile(relative_difference(one, got), 99) > 10 * RELATIVE_P99, change


def test_a_spectral_atmosphere_is_exported_as_its_rgb_atmosphere(gl):
    """generate_shader (every target, uniforms and baked), the table and sky-view passes and the GL backend take a
    16-wavelength atmosphere as atmos.rgb_atmosphere makes it (680, 550, 440 nm): the same text, and the same three
    channels of pixels and tables, where a vec3 uniform would otherwise refuse 16 values."""
    spectral = atmos.preset("earth_full", wavelengths=np.linspace(0.40, 0.70, 16), **AEROSOL)
    rgb = atmos.rgb_atmosphere(spectral)
    for target in TARGETS:
        for baked in (False, True):
            assert generate_shader(target, spectral, baked=baked) == generate_shader(target, rgb, baked=baked)
    assert "const vec3 c_wavelengths = vec3(0.68, 0.55, 0.44);" in generate_shader("glsl", spectral, baked=True)
    assert _glsl.generate_table_shader("multiple", "glsl", spectral) == _glsl.generate_table_shader("multiple", "glsl", rgb)
    assert _glsl.generate_sky_view_shader("webgl", spectral) == _glsl.generate_sky_view_shader("webgl", rgb)
    scene = atmos.example_scene("space", width=32, height=18, atmosphere=spectral).replace(scattering="multiple")
    got = gl.render_scene_glsl(scene)
    assert got.shape == (18, 32, 3) and got.max() > 0
    assert np.array_equal(got, gl.render_scene_glsl(scene.replace(atmosphere=rgb)))
    tables, expected = gl.glsl_tables(spectral), gl.glsl_tables(rgb)
    assert all(np.array_equal(tables[name], expected[name]) for name in _glsl.TABLE_PASSES)


def test_multiple_scattering_brightens_and_the_ground_is_lit(gl):
    """On earth_full the multiple-scattering image is brighter than the single one, and a grey albedo brightens the ground."""
    scene = scenes()["full_space"]
    single, transmittance = gl.render_scene_glsl(scene, return_transmittance=True)
    multiple = gl.render_scene_glsl(scene.replace(scattering="multiple"))
    black = gl.render_scene_glsl(scene.replace(atmosphere=atmos.preset("earth_full", surface_albedo=0.0)))
    ground = transmittance.max(axis=-1) == 0
    assert ground.any()
    assert multiple.mean() > 1.05 * single.mean()
    assert single[ground].mean() > 1.5 * black[ground].mean()


def test_gl_backend_refuses_an_unknown_scattering(gl):
    """scattering= must be one of atmos.SCATTERINGS: a SceneError naming it."""
    scene = atmos.example_scene("space", width=8, height=8)
    with pytest.raises(atmos.SceneError, match="scattering"):
        gl.render_scene_glsl(scene, scattering="double")
