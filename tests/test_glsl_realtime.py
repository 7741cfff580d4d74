"""The table-driven ("tables") GLSL path: validation, its errors, and parity with JAX per parity scene.

The reference is JAX's float32 render of each scene with ``quadrature="gauss"`` at the scene's
16×8 steps (tests/test_glsl.py's ``jax_reference``, on the same rays): the sky-view pass
integrates every texel's ray by that scheme, so the difference measured is the table lookup's.
(The midpoint scheme at 16×8 is itself up to ~13 % off the converged sky on the ground views.)
"""

from __future__ import annotations

import numpy as np
import pytest
import test_glsl
from test_glsl import PARITY_SCENES, p99_and_max, same_rays, validate

import atmos
from atmos import _glsl
from atmos._glsl import SHADER_MODES, generate_shader, generate_sky_view_shader, with_defines

# tests/test_glsl.py's fixtures: the headless GL backend, and JAX's renders of its scenes.
gl = test_glsl.gl
jax_reference = test_glsl.jax_reference

#: p99 of the per-pixel relative difference (tests/test_glsl.py's relative_difference) that the
#: tables mode must reach on each parity scene: the real-time goal of issue 14, item 4.
TABLES_P99 = 1e-2


@pytest.mark.parametrize("target", ["glsl", "webgl"])
@pytest.mark.parametrize("scattering", [0, 1], ids=["single", "multiple"])
def test_tables_mode_shaders_validate(tmp_path, target, scattering):
    """The shaders of the tables mode (the sky-view pass, its cells pass, and the image's lookup with and without
    its directly integrated pixels, in one draw or two) compile with glslangValidator for both targets, with single and multiple scattering."""
    define = f"ATMOS_SCATTERING {scattering}"
    validate(tmp_path, with_defines(generate_sky_view_shader(target), define), f"sky_view_{target}")
    validate(tmp_path, with_defines(generate_sky_view_shader(target, cells=True), define), f"sky_view_cells_{target}")
    for direct in (0, 1):
        source = with_defines(generate_shader(target, mode="tables"), define, f"SKY_VIEW_DIRECT {direct}")
        validate(tmp_path, source, f"tables_{target}_{direct}")
    for draw in (1, 2):  # the two image draws of atmos._gl (split_draws)
        source = with_defines(generate_shader(target, mode="tables"), define, f"SKY_VIEW_PASS {draw}")
        validate(tmp_path, source, f"tables_{target}_pass{draw}")


def test_unknown_mode_and_shadertoy_tables_are_input_errors():
    """An unknown mode, and the tables mode for Shadertoy (which has no render passes), raise InputError naming
    ``mode``; the sky-view pass likewise refuses Shadertoy."""
    assert SHADER_MODES == ("direct", "tables")
    for target, mode in (("glsl", "table"), ("shadertoy", "tables")):
        with pytest.raises(atmos.InputError) as caught:
            generate_shader(target, mode=mode)
        assert caught.value.field == "mode"
    with pytest.raises(atmos.InputError):
        generate_sky_view_shader("shadertoy")


def test_direct_mode_is_the_default_shader():
    """``mode="direct"`` is the default and generates the same source as before the tables mode existed (no
    realtime library in it), so the reference path is untouched."""
    for target in ("glsl", "webgl", "shadertoy"):
        source = generate_shader(target)
        assert generate_shader(target, mode="direct") == source
        assert "sky_view_radiance" not in source


def test_gl_backend_refuses_an_unknown_mode(gl):
    """render_glsl rejects a mode it does not know with InputError naming ``mode``, before drawing."""
    scene = atmos.example_scene("space", width=8, height=8)
    with pytest.raises(atmos.InputError) as caught:
        gl.render_glsl(scene.atmosphere, scene.camera, scene.sun_direction, mode="fast")
    assert caught.value.field == "mode"


@pytest.mark.parametrize("name", PARITY_SCENES)
def test_tables_mode_matches_jax(gl, jax_reference, name):
    """On JAX's own rays the tables mode is within TABLES_P99 (p99 relative difference over non-black pixels) of
    JAX's gauss render; its background transmittance within 1e-2 at p99.9 (the lookup interpolates it), and the
    same pixels hit the planet."""
    radiance, transmittance = jax_reference(name, "gauss")
    got, got_transmittance = same_rays(gl, name, "gauss", mode="tables")
    p99, worst = p99_and_max(got, radiance)
    trans_difference = np.abs(got_transmittance - transmittance).max(axis=-1)
    print(f"{name} tables: p99 {p99:.2e}, max {worst:.2e}, |ΔT| max {trans_difference.max():.2e}")
    assert p99 <= TABLES_P99
    assert np.percentile(trans_difference, 99.9) <= 1e-2
    assert np.array_equal(got_transmittance.max(axis=-1) == 0, transmittance.max(axis=-1) == 0)


@pytest.mark.parametrize("direct_tiles", [False, True], ids=["one_triangle", "tiles"])
@pytest.mark.parametrize("name", ["space", "twilight_from_space"])
def test_split_draws_match_the_one_draw(gl, name, direct_tiles):
    """The image drawn as the lookup and then, under the depth test, the directly integrated pixels (split_draws,
    the CPU rasterisers' path: the second draw one triangle, llvmpipe's, or over the flagged screen tiles only,
    SwiftShader's) is the one draw with its branch (a GPU's) to float rounding (the hardware's bilinear
    weights against sky_view_bilinear's arithmetic, ~5e-7 on llvmpipe): the same pixels are integrated directly
    (the cells pass's flags are the one draw's spread test), by the same code. Where the flags differed, or the
    depth test or the tiles let no pixel (or every pixel) through, the shadow edge's pixels would be off by up to
    ~20 % (direct_pixels=False's error), so the lookup-only image must differ from both by much more than they
    differ from each other."""
    one, one_transmittance = same_rays(gl, name, "gauss", mode="tables", split_draws=False)
    split, split_transmittance = same_rays(gl, name, "gauss", mode="tables", direct_tiles=direct_tiles)
    lookup, _ = same_rays(gl, name, "gauss", mode="tables", direct_pixels=False)
    split_p99, split_worst = p99_and_max(split, one)
    _, lookup_worst = p99_and_max(lookup, one)
    print(f"{name} split vs one draw: p99 {split_p99:.2e}, max {split_worst:.2e}; lookup only max {lookup_worst:.2e}")
    assert split_worst <= 1e-5
    assert lookup_worst > 100 * max(split_worst, 1e-6)
    assert np.allclose(split_transmittance, one_transmittance, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("name", ["full_space", "full_ground", "full_aerosol_ground"])
def test_tables_mode_with_multiple_scattering_matches_jax(gl, jax_reference, name):
    """With every order of scattering (earth_full: absorption, a lit ground, the table passes; also with a spectral,
    two-lobe aerosol, test_glsl.AEROSOL) the tables mode is
    within TABLES_P99 of JAX's gauss render at p99, as single scattering is: the orders >= 2 come from the same
    tables in the sky-view pass and in the pixels integrated directly."""
    radiance, _ = jax_reference(name, "gauss", "multiple")
    got, _ = same_rays(gl, name, "gauss", "multiple", mode="tables")
    p99, worst = p99_and_max(got, radiance)
    print(f"{name} tables multiple: p99 {p99:.2e}, max {worst:.2e}")
    assert p99 <= TABLES_P99


def test_sky_view_constants_are_the_shaders():
    """The sizes and node counts the Python side exports (for the viewer) are the ones compiled into the pass."""
    source = generate_sky_view_shader("webgl")
    width, height = _glsl.SKY_VIEW_SIZE
    for define in (f"SKY_VIEW_WIDTH {width}", f"SKY_VIEW_HEIGHT {height}", f"SKY_VIEW_STEPS {_glsl.SKY_VIEW_STEPS}",
                   f"SKY_VIEW_SUN_STEPS {_glsl.SKY_VIEW_SUN_STEPS}", f"SKY_VIEW_MULTIPLE_STEPS {_glsl.SKY_VIEW_MULTIPLE_STEPS}"):
        assert f"#define {define}\n" in source
    for k, name in enumerate(_glsl.SKY_VIEW_TEXTURES):
        assert f"layout(location = {k}) out vec4 {name[2:]};" in source
        assert f"uniform sampler2D {name};" in generate_shader("webgl", mode="tables")


@pytest.mark.parametrize("name", ["space", "oneil_space", "twilight_from_space"])
def test_atmosphere_scissor_holds_every_ray_that_meets_the_atmosphere(name):
    """The split draws look up only the pixels in atmosphere_scissor's box: every pixel whose ray (JAX's camera_rays)
    meets the atmosphere's sphere lies inside it, so nothing outside is wrongly left black; and from space the box is
    a small part of the image (the views here see the whole atmosphere, well under half of the pixels), which is the
    saving. A camera inside the atmosphere gets no box (the whole image)."""
    from atmos import _gl
    from atmos._camera import camera_rays

    scene = test_glsl.scenes()[name]
    camera = scene.camera.resized(320, 180)
    radius = float(scene.atmosphere.atmosphere_radius)
    box = _gl.atmosphere_scissor(camera, radius)
    assert box is not None
    x, y, w, h = box
    origin, directions = (np.asarray(v, dtype=np.float64) for v in camera_rays(camera))
    origin = np.broadcast_to(origin, directions.shape)
    b = np.sum(origin * directions, axis=-1)
    c = np.sum(origin * origin, axis=-1) - radius**2
    meets = (b * b - c > 0) & (b < 0)  # the camera is outside: the sphere ahead
    rows, columns = np.nonzero(meets)
    gl_rows = camera.height - 1 - rows  # the box's y counts from the bottom
    assert meets.any()
    assert columns.min() >= x and columns.max() < x + w and gl_rows.min() >= y and gl_rows.max() < y + h
    assert w * h < 0.5 * camera.width * camera.height
    inside = atmos.example_scene("ground", width=32, height=18)
    assert _gl.atmosphere_scissor(inside.camera, float(inside.atmosphere.atmosphere_radius)) is None


@pytest.mark.parametrize("name", ["space", "full_ground"])
def test_unrolled_line_rule_is_the_loop(gl, monkeypatch, name):
    """The tables mode's line integrals, summed by the generated line_gauss_sum (the rule's nodes and weights as
    literals, ATMOS_LINE_STEPS), give the image the library's loop over the node arrays gives, to the bit: the
    same terms in the same order."""
    from atmos._gl import _programs
    from atmos._glsl import _sky_view

    scene = test_glsl.scenes()[name].replace(scattering="multiple" if name.startswith("full") else "single")
    unrolled = gl.render_scene_glsl(scene, mode="tables", return_transmittance=True)
    assert "#define ATMOS_LINE_STEPS" in _glsl.generate_sky_view_shader("glsl")
    monkeypatch.setattr(_sky_view, "_line_gauss_sum", lambda steps: "")
    _programs._programs.clear()
    try:
        looped = gl.render_scene_glsl(scene, mode="tables", return_transmittance=True)
    finally:
        _programs._programs.clear()
    assert np.array_equal(unrolled[0], looped[0]) and np.array_equal(unrolled[1], looped[1])
