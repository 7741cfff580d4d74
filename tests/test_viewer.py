"""The WebGL2 viewer (``atmos view``): its page driven in Debian's Chromium (SwiftShader WebGL2)
through Playwright; its server is ``tests/test_viewer_server.py``."""

from __future__ import annotations

import json
from pathlib import Path
from unittest import mock

import numpy as np
import OpenImageIO as oiio
import pytest
from conftest import missing_tool, realtime_tables, require_gl
from test_glsl import AEROSOL
from viewer_cases import FIT_ATMOSPHERE

import atmos
from atmos._app._viewer import ViewerServer, view_data

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
def _need_browser():
    """Chromium and Playwright, or a skip (locally) / a failure (in CI) saying what is missing."""
    missing = []
    if not Path(CHROMIUM).exists():
        missing.append(f"{CHROMIUM} (apt-get install chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("playwright (pip install playwright; never `playwright install`)")
    if missing:
        missing_tool("the viewer tests need " + " and ".join(missing))


@pytest.fixture(scope="module")
def browser():
    _need_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


def open_viewer(browser, url: str, width: int = 480, height: int = 270):
    """A new page on the viewer, ready and drawn once; ``page.errors`` collects console errors."""
    page = browser.new_page(viewport={"width": width, "height": height}, accept_downloads=True)
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.goto(url)
    page.evaluate("() => window.atmos.ready")
    page.wait_for_function("() => window.atmos.frameCount() > 0")
    return page


def canvas_pixels(page) -> np.ndarray:
    """The canvas's current 8-bit RGBA pixels (bottom row first), drawn afresh."""
    data = page.evaluate(
        """() => { const gl = window.atmos.gl; window.atmos.draw();
        const w = gl.drawingBufferWidth, h = gl.drawingBufferHeight, a = new Uint8Array(w * h * 4);
        gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, a); return [w, h, Array.from(a)]; }"""
    )
    w, h, values = data
    return np.asarray(values, dtype=np.uint8).reshape(h, w, 4)


def relative_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per non-black pixel, max_c |a_c − b_c| / max(max_c b_c, floor), floor = 1e-6 · max radiance of ``b``."""
    floor = 1e-6 * float(b.max())
    difference = np.abs(a - b).max(axis=-1) / np.maximum(b.max(axis=-1), floor)
    non_black = np.maximum(a.max(axis=-1), b.max(axis=-1)) > 0
    return difference[non_black]


# -- the page ------------------------------------------------------------------------------


def test_page_loads_a_fit_result_without_errors_and_draws(browser, server, tmp_path):
    """The page loads a fit-result JSON with no console errors and its screenshot is not blank."""
    page = open_viewer(browser, server.url)
    shot = tmp_path / "shot.png"
    page.screenshot(path=str(shot))
    image = oiio.ImageInput.open(str(shot))
    pixels = image.read_image(format="uint8")
    image.close()
    left = np.asarray(pixels)[:, : pixels.shape[1] // 3, :3]  # left of the control panel
    assert page.errors == []
    assert left.max() > 40 and left.std() > 2
    page.close()


def test_each_control_shows_the_files_exact_value(browser, server):
    """Every schema parameter has a number input (RGB: key[0..2]) whose value is the file's number exactly."""
    page = open_viewer(browser, server.url)
    for p in atmos.PARAMETERS:
        expected = FIT_ATMOSPHERE[p.key]
        if p.shape == ():
            assert float(page.input_value(f'input[name="{p.key}"]')) == expected, p.key
        else:
            got = [float(page.input_value(f'input[name="{p.key}[{i}]"]')) for i in range(3)]
            assert got == expected, p.key
    assert page.evaluate("() => window.atmos.getParams()") == atmos.Atmosphere.from_dict(FIT_ATMOSPHERE).to_dict()
    assert page.errors == []
    page.close()


def test_changing_a_control_changes_the_pixels(browser, server):
    """Typing a new K_R into its control, then switching to the ground view, each re-render different pixels
    (on a 240×135 page, where a SwiftShader frame costs a quarter of one at 480×270)."""
    page = open_viewer(browser, server.url, width=240, height=135)
    page.evaluate("() => window.atmos.setView({sunAz: 30, sunEl: 20})")
    before = canvas_pixels(page)
    frames = page.evaluate("() => window.atmos.frameCount()")
    page.fill('input[name="K_R"]', "0.0004")
    page.wait_for_function("n => window.atmos.frameCount() > n", arg=frames)
    assert page.evaluate("() => window.atmos.getParams().K_R") == 0.0004
    after = canvas_pixels(page)
    assert np.abs(after.astype(int) - before.astype(int)).max() > 10
    page.select_option("#mode", "ground")
    ground = canvas_pixels(page)
    assert np.abs(ground.astype(int) - after.astype(int)).max() > 10
    assert page.errors == []
    page.close()


# The readback view: 64×36 (556 rays meet the atmosphere: one tile of 1024 on one device, so each
# configuration compiles once in JAX; the page's draws at this size cost little).
READBACK_WIDTH, READBACK_HEIGHT = 64, 36
READBACK_CONFIGURATIONS = [("earth", "midpoint", "single"), ("earth", "gauss", "single"), ("earth", "midpoint", "multiple"),
                           ("aerosol", "midpoint", "single"), ("aerosol", "gauss", "single"),
                           ("aerosol", "midpoint", "multiple"), ("full", "gauss", "single")]
#: The readback's atmospheres: earth, earth with a spectral, two-lobe aerosol (test_glsl.AEROSOL), and earth_full,
#: whose ozone the gauss march integrates only in programs linked with ATMOS_OZONE 1 (the page's physicsDefines).
READBACK_ATMOSPHERES = {"earth": atmos.preset("earth"), "aerosol": atmos.preset("earth", **AEROSOL),
                        "full": atmos.preset("earth_full")}


@pytest.fixture(scope="module")
def readback(browser, server):
    """``readback(quadrature, scattering, atmosphere="earth")``: (the viewer's renderFloat (36, 64, 4), JAX's
    (radiance, transmittance)) of the 64×36 space view of one of READBACK_ATMOSPHERES, 16×8 steps, each computed once
    per module on one small page (whose parameters are earth's between calls)."""
    import jax

    import atmos._render

    page = open_viewer(browser, server.url, width=160, height=90)
    earth = READBACK_ATMOSPHERES["earth"]
    scene = atmos.example_scene("space", width=READBACK_WIDTH, height=READBACK_HEIGHT, atmosphere=earth)
    page.evaluate("p => window.atmos.setParams(p)", earth.to_dict())
    args = {**scene.camera.to_dict(), "sun_direction": [float(v) for v in scene.sun_direction], "view_steps": 16,
            "sun_steps": 8}
    cache = {}

    def get(quadrature, scattering, atmosphere="earth"):
        key = atmosphere, quadrature, scattering
        if key not in cache:
            chosen = READBACK_ATMOSPHERES[atmosphere]
            page.evaluate("p => window.atmos.setParams(p)", chosen.to_dict())
            try:
                values = page.evaluate("async a => Array.from(await window.atmos.renderFloat(a))",
                                       {**args, "quadrature": quadrature, "scattering": scattering})
            finally:
                page.evaluate("p => window.atmos.setParams(p)", earth.to_dict())
            got = np.asarray(values, dtype=np.float32).reshape(READBACK_HEIGHT, READBACK_WIDTH, 4)
            with mock.patch.object(atmos._render, "render_devices", lambda: jax.devices()[:1]), realtime_tables():
                expected = atmos.render(chosen, scene.camera, scene.sun_direction, view_steps=16, sun_steps=8,
                                        quadrature=quadrature, scattering=scattering, return_transmittance=True)
            cache[key] = got, tuple(np.asarray(x) for x in expected)
        return cache[key]

    get.page = page
    yield get
    page.close()


@pytest.mark.parametrize("atmosphere, quadrature, scattering", READBACK_CONFIGURATIONS)
def test_float_readback_matches_jax(readback, atmosphere, quadrature, scattering):
    """renderFloat of a 64×36 space view of earth (and of earth with a spectral, two-lobe aerosol: the page's
    u_angstrom_exponent, u_g2, u_g2_weight; and of earth_full, with ozone) matches atmos.render (float32, 16×8 steps,
    the same quadrature and
    scattering; multiple through the page's table passes) to p99 ≤ 1e-3, and its alpha is the mean transmittance."""
    got, (radiance, transmittance) = readback(quadrature, scattering, atmosphere)
    assert radiance.dtype == np.float32
    rel = relative_difference(got[..., :3], radiance)
    p99 = float(np.percentile(rel, 99))
    print(f"viewer {atmosphere} {quadrature} {scattering} vs JAX: p99 {p99:.2e}, max {rel.max():.2e} over {rel.size} "
          "pixels")
    assert rel.size > 0.05 * READBACK_WIDTH * READBACK_HEIGHT
    assert p99 <= 1e-3
    assert np.percentile(np.abs(got[..., 3] - transmittance.mean(axis=-1)), 99) <= 1e-3
    assert readback.page.errors == []


def test_multiple_scattering_readback_is_brighter(readback):
    """The viewer's multiple-scattering image is brighter than its single one (the tables add light, not nothing)."""
    multiple, _ = readback("midpoint", "multiple")
    single, _ = readback("midpoint", "single")
    assert multiple[..., :3].mean() > 1.05 * single[..., :3].mean()


def test_aerosol_readback_is_not_earths(readback):
    """The aerosol's readback differs from earth's by more than five times the readback's tolerance (so the parity
    above would catch a page that did not send u_angstrom_exponent, u_g2 and u_g2_weight), single and multiple alike
    (from space, where the aerosol is a small part of the light: ~1 % at p99)."""
    for scattering in ("single", "multiple"):
        aerosol, _ = readback("midpoint", scattering, "aerosol")
        earth, _ = readback("midpoint", scattering)
        assert np.percentile(relative_difference(aerosol[..., :3], earth[..., :3]), 99) > 5e-3, scattering


def test_aerosol_controls_drive_the_uniforms_and_rebuild_the_tables(browser, server):
    """angstrom_exponent, g2 and g2_weight have controls (from the schema) showing the file's values; typing a new
    value into each re-renders different pixels of the ground view and, with multiple scattering, rebuilds the table
    passes (the Mie moments and the tables follow the phase and the Ångström factor) with no GL or console errors
    (240×135 page)."""
    page = open_viewer(browser, server.url, width=240, height=135)
    page.select_option("#mode", "ground")
    page.select_option("#render", "direct")
    page.select_option("#scattering", "multiple")
    page.evaluate("() => window.atmos.setView({sunAz: 30, sunEl: 20})")
    before = canvas_pixels(page)
    builds = page.evaluate("() => window.atmos.tableBuilds()")
    for key, value in (("angstrom_exponent", "-1"), ("g2", "0.5"), ("g2_weight", "0.9")):
        assert float(page.input_value(f'input[name="{key}"]')) == FIT_ATMOSPHERE[key], key
        page.fill(f'input[name="{key}"]', value)
        after = canvas_pixels(page)
        assert page.evaluate("() => window.atmos.getParams()")[key] == float(value), key
        assert page.evaluate("() => window.atmos.tableBuilds()") == builds + 1, key
        assert np.abs(after.astype(int) - before.astype(int)).max() > 2, key
        before, builds = after, builds + 1
    assert page.evaluate("() => window.atmos.gl.getError()") == 0
    assert page.errors == []
    page.close()


def test_save_and_reload_round_trip_is_exact(browser, server, tmp_path):
    """Save parameters downloads JSON that load_atmosphere reads back exactly, and a viewer of it shows the same values."""
    page = open_viewer(browser, server.url)
    changed = {"g": -0.3333333333333333, "wavelengths": [0.7000000000000001, 0.55, 0.4400000000000001]}
    page.evaluate("p => window.atmos.setParams(p)", changed)
    expected = atmos.Atmosphere.from_dict({**FIT_ATMOSPHERE, **changed}).to_dict()
    with page.expect_download() as info:
        page.click("#save")
    saved = tmp_path / "saved.json"
    info.value.save_as(saved)
    assert json.loads(saved.read_text(encoding="utf-8")) == expected
    assert atmos.load_atmosphere(saved).to_dict() == expected
    page.close()
    with ViewerServer(view_data(saved)).start() as again:
        page = open_viewer(browser, again.url)
        assert page.evaluate("() => window.atmos.getParams()") == expected
        assert float(page.input_value('input[name="wavelengths[2]"]')) == expected["wavelengths"][2]
        assert page.errors == []
        page.close()


# -- scattering: single and multiple ---------------------------------------------------------------


def test_scattering_control_switches_live_and_rebuilds_tables_only_on_parameter_changes(browser, server):
    """In the reference (direct) mode the scattering select offers single and multiple; multiple builds the table passes once, a sun move reuses them,
    a parameter change rebuilds them, and the pixels differ between the modes, with no GL or console errors
    (on a 240×135 page: a SwiftShader frame costs about 2 s at 480×270)."""
    page = open_viewer(browser, server.url, width=240, height=135)
    page.select_option("#render", "direct")  # the reference mode: single scattering needs no tables
    assert [o for o in page.eval_on_selector_all("#scattering option", "os => os.map(o => o.value)")] == list(atmos.SCATTERINGS)
    page.evaluate("() => window.atmos.setView({sunAz: 30, sunEl: 20})")
    single = canvas_pixels(page)
    assert page.evaluate("() => window.atmos.tableBuilds()") == 0
    page.select_option("#scattering", "multiple")
    multiple = canvas_pixels(page)
    assert page.evaluate("() => window.atmos.tableBuilds()") == 1
    assert np.abs(multiple.astype(int) - single.astype(int)).max() > 5
    page.evaluate("() => window.atmos.setView({sunAz: 40})")
    canvas_pixels(page)
    assert page.evaluate("() => window.atmos.tableBuilds()") == 1
    page.fill('input[name="K_R"]', "0.0004")
    canvas_pixels(page)
    assert page.evaluate("() => window.atmos.tableBuilds()") == 2
    print(f"table passes in Chromium: {page.evaluate('() => window.atmos.tableMs()'):.1f} ms")
    assert page.evaluate("() => window.atmos.gl.getError()") == 0
    assert page.errors == []
    page.close()


def test_a_scenes_scattering_is_the_initial_choice(browser, tmp_path):
    """A scene file with "scattering": "multiple" opens with that choice selected and the tables built for the first
    frame (params.json carries the Scene's scattering field)."""
    scene = atmos.example_scene("space", width=64, height=36).replace(scattering="multiple")
    path = tmp_path / "multiple.scene.json"
    path.write_text(json.dumps(scene.to_dict()), encoding="utf-8")
    assert view_data(path)["scattering"] == "multiple"
    with ViewerServer(view_data(path)).start() as srv:
        page = open_viewer(browser, srv.url, width=160, height=90)
        assert page.input_value("#scattering") == "multiple"
        assert page.evaluate("() => window.atmos.tableBuilds()") == 1
        assert page.errors == []
        page.close()


# -- camera projections -------------------------------------------------------------------------


def test_projection_control_switches_to_different_finite_images(browser, server):
    """The projection select offers atmos.PROJECTIONS; fisheye and equirectangular each render an image unlike the
    pinhole one, the fisheye's corners (outside its image circle) are black, and nothing raises a GL or console error
    (on a 240×135 page, the ground view: every projection sees sky)."""
    page = open_viewer(browser, server.url, width=240, height=135)
    assert page.eval_on_selector_all("#projection option", "os => os.map(o => o.value)") == list(atmos.PROJECTIONS)
    page.select_option("#mode", "ground")
    page.evaluate("() => window.atmos.setView({sunAz: 30, sunEl: 20})")
    images = {"pinhole": canvas_pixels(page)}
    for name in ("fisheye", "equirectangular"):
        page.select_option("#projection", name)
        images[name] = canvas_pixels(page)
    for name in ("fisheye", "equirectangular"):
        assert np.abs(images[name].astype(int) - images["pinhole"].astype(int)).max() > 10, name
        assert images[name][..., :3].max() > 40, name
    assert np.abs(images["fisheye"].astype(int) - images["equirectangular"].astype(int)).max() > 10
    fisheye = images["fisheye"]
    for corner in (fisheye[0, 0], fisheye[0, -1], fisheye[-1, 0], fisheye[-1, -1]):
        assert list(corner) == [0, 0, 0, 255]
    assert images["equirectangular"][[0, -1]][..., :3].max() > 0  # the zenith and nadir rows are not blank
    assert page.evaluate("() => window.atmos.gl.getError()") == 0
    assert page.errors == []
    page.close()


@pytest.mark.parametrize("projection", ["fisheye", "equirectangular"])
def test_float_readback_of_other_projections_matches_jax(readback, projection):
    """renderFloat of the 64×36 earth ground view as a 200° fisheye or an equirectangular map is finite, 0 outside
    atmos.pixel_mask (alpha too) and matches atmos.render to p99 ≤ 1e-3 (so the page's cameraBasis, webgl.js's, and the
    shader's projections are atmos.camera_rays')."""
    import jax

    import atmos._render

    page = readback.page
    earth = atmos.preset("earth")
    scene = atmos.example_scene("ground", width=READBACK_WIDTH, height=READBACK_HEIGHT, atmosphere=earth)
    camera = atmos.Camera(**scene.camera.to_dict() | {"projection": projection, "fov_deg": 200.0})
    args = {**camera.to_dict(), "sun_direction": [float(v) for v in scene.sun_direction], "view_steps": 16, "sun_steps": 8}
    values = page.evaluate("async a => Array.from(await window.atmos.renderFloat(a))", args)
    got = np.asarray(values, dtype=np.float32).reshape(READBACK_HEIGHT, READBACK_WIDTH, 4)
    with mock.patch.object(atmos._render, "render_devices", lambda: jax.devices()[:1]):
        radiance = np.asarray(atmos.render(earth, camera, scene.sun_direction, view_steps=16, sun_steps=8))
    mask = atmos.pixel_mask(camera)
    assert np.all(np.isfinite(got))
    assert np.all(got[~mask] == 0)
    rel = relative_difference(got[..., :3], radiance)
    p99 = float(np.percentile(rel, 99))
    print(f"viewer {projection} vs JAX: p99 {p99:.2e}, max {rel.max():.2e} over {rel.size} pixels")
    assert rel.size > 0.05 * READBACK_WIDTH * READBACK_HEIGHT and p99 <= 1e-3
    assert page.errors == []


def test_a_scenes_projection_is_the_initial_choice(browser, tmp_path):
    """A scene whose camera is a 200° fisheye opens with that projection selected (params.json carries the camera's
    projection) and draws black corners outside the image circle, with no console errors."""
    scene = atmos.example_scene("ground", width=64, height=36)
    scene = scene.replace(camera=atmos.Camera(**scene.camera.to_dict() | {"projection": "fisheye", "fov_deg": 200.0}))
    path = tmp_path / "fisheye.scene.json"
    path.write_text(json.dumps(scene.to_dict()), encoding="utf-8")
    assert view_data(path)["camera"]["projection"] == "fisheye"
    with ViewerServer(view_data(path)).start() as srv:
        page = open_viewer(browser, srv.url, width=160, height=90)
        assert page.input_value("#projection") == "fisheye"
        pixels = canvas_pixels(page)
        assert list(pixels[0, 0]) == [0, 0, 0, 255] and pixels[pixels.shape[0] // 2, pixels.shape[1] // 2, :3].max() > 0
        assert page.errors == []
        page.close()


# -- render modes: real time (tables) and the reference (direct) ------------------------------------

# The reference the real-time readback is held to: the direct march converged (gauss, 32×16 nodes);
# the viewer's default direct 16×8 midpoint march is itself ~1e-1 off near the horizon.
REFERENCE_STEPS = {"quadrature": "gauss", "view_steps": 32, "sun_steps": 16}


def _render_float(page, camera: atmos.Camera, sun_direction, **options) -> np.ndarray:
    """The page's renderFloat of ``camera`` as a (height, width, 4) float32 array."""
    args = {**camera.to_dict(), "sun_direction": [float(v) for v in sun_direction], **options}
    values = page.evaluate("async a => Array.from(await window.atmos.renderFloat(a))", args)
    return np.asarray(values, dtype=np.float32).reshape(camera.height, camera.width, 4)


def _real_time_against_reference(page, view: str, scattering: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(relative radiance difference per pixel, real-time alpha, reference alpha) of the 64×36 earth ``view``."""
    earth = atmos.preset("earth")
    scene = atmos.example_scene(view, width=READBACK_WIDTH, height=READBACK_HEIGHT, atmosphere=earth)
    reference = _render_float(page, scene.camera, scene.sun_direction, scattering=scattering, **REFERENCE_STEPS)
    real_time = _render_float(page, scene.camera, scene.sun_direction, scattering=scattering, mode="tables")
    return relative_difference(real_time[..., :3], reference[..., :3]), real_time[..., 3], reference[..., 3]


# p99 bounds of the real-time ground view against the converged direct march, by scattering. Measured on
# SwiftShader: 5.2e-3 single; 8.8e-3 multiple (1.8e-2 when last measured, before this session's changes to the
# tables mode), whose orders >= 2 the sky-view pass marches in SKY_VIEW_MULTIPLE_STEPS = 16 cells (it was 5.8e-3
# at 32); the default direct 16×8 midpoint march is off by 1.2e-1 (single) there.
REAL_TIME_P99 = {"single": 1e-2, "multiple": 3e-2}


@pytest.mark.parametrize("scattering", atmos.SCATTERINGS)
def test_real_time_readback_of_the_ground_view_is_close_to_the_reference(readback, scattering):
    """renderFloat in the real-time mode (the sky-view pass, then the lookup) of the 64×36 earth ground view agrees
    with the page's own direct march converged (gauss 32×16) to p99 ≤ REAL_TIME_P99 in radiance and 1e-3 in alpha,
    with no GL or console error."""
    page = readback.page  # earth's parameters, set by the fixture
    rel, alpha, reference_alpha = _real_time_against_reference(page, "ground", scattering)
    p50, p99 = np.percentile(rel, [50, 99])
    print(f"viewer real time vs direct gauss 32x16, ground {scattering}: p50 {p50:.1e}, p99 {p99:.1e}, "
          f"max {rel.max():.1e} over {rel.size} pixels")
    assert rel.size > 0.5 * READBACK_WIDTH * READBACK_HEIGHT  # the ground view is sky and ground everywhere
    assert p99 <= REAL_TIME_P99[scattering]
    assert np.percentile(np.abs(alpha - reference_alpha), 99) <= 1e-3
    assert page.evaluate("() => window.atmos.gl.getError()") == 0
    assert page.errors == []


@pytest.mark.parametrize("scattering", atmos.SCATTERINGS)
def test_real_time_readback_matches_the_gl_backends_tables_mode(readback, scattering):
    """The page's real-time passes are atmos._gl.render_glsl(mode="tables")'s: the 64×36 earth ground view read back
    from Chromium (SwiftShader) and rendered headlessly (Mesa llvmpipe) from the same generated shaders agree to
    p99 ≤ 1e-3 in radiance and alpha (measured: 1.7e-4 and 3e-5), so the page binds the same tables, uniforms and
    sky-view textures as the Python backend."""
    _gl = require_gl()
    earth = atmos.preset("earth")
    scene = atmos.example_scene("ground", width=READBACK_WIDTH, height=READBACK_HEIGHT, atmosphere=earth)
    radiance, transmittance = _gl.render_glsl(earth, scene.camera, scene.sun_direction, scattering=scattering,
                                              mode="tables", target="webgl", return_transmittance=True)
    got = _render_float(readback.page, scene.camera, scene.sun_direction, scattering=scattering, mode="tables")
    rel = relative_difference(got[..., :3], np.asarray(radiance))
    p99 = float(np.percentile(rel, 99))
    print(f"viewer real time vs render_glsl(mode='tables'), ground {scattering}: p99 {p99:.1e}, max {rel.max():.1e}")
    assert rel.size > 0.5 * READBACK_WIDTH * READBACK_HEIGHT and p99 <= 1e-3
    assert np.percentile(np.abs(got[..., 3] - np.asarray(transmittance).mean(axis=-1)), 99) <= 1e-3


@pytest.mark.parametrize("scattering", atmos.SCATTERINGS)
def test_real_time_readback_of_the_space_view_is_close_to_the_reference(readback, scattering):
    """From space (the 64×36 earth view from 21 896 km) the real-time readback's median pixel is within 2e-3 of the
    converged direct march (the limb's few pixels, between the table's sky and ground halves, are not held to it)."""
    rel, _, _ = _real_time_against_reference(readback.page, "space", scattering)
    print(f"viewer real time vs direct gauss 32x16, space {scattering}: p50 {np.median(rel):.1e}")
    assert np.median(rel) <= 2e-3


def _need_split_draws(page) -> None:
    """Skip (fail in CI, which runs SwiftShader: RGBA32F filterable there) where the page draws real time as one draw."""
    if not page.evaluate("() => window.atmos.splitDraws"):
        missing_tool("this WebGL2 cannot filter the sky-view textures (no OES_texture_float_linear): no split draws")


def test_real_time_split_draws_match_the_one_draw(readback):
    """The page's split draws (the cells pass, the LINEAR-filtered lookup flagging pixels in depth, their direct
    integral under the depth test, the scissor box and fill from space) give the one draw's image (SKY_VIEW_PASS 0,
    texelFetch and the branch) to the filter's rounding, on the 160×90 earth view from space with its terminator:
    were a flag lost or the depth test to pass every pixel or none, the terminator's pixels would be off by up to
    ~20 %, and a box too small would blacken the limb."""
    page = readback.page
    _need_split_draws(page)
    earth = atmos.preset("earth")
    scene = atmos.example_scene("space", width=160, height=90, atmosphere=earth)
    split = _render_float(page, scene.camera, scene.sun_direction, mode="tables", split_draws=True)
    one = _render_float(page, scene.camera, scene.sun_direction, mode="tables", split_draws=False)
    rel = relative_difference(split[..., :3], one[..., :3])
    p99 = float(np.percentile(rel, 99))
    print(f"viewer split draws vs one draw, space 160x90: p99 {p99:.1e}, max {rel.max():.1e} over {rel.size} pixels")
    assert rel.size > 0.1 * 160 * 90  # the planet and its limb
    assert p99 <= SPLIT_P99 and rel.max() <= SPLIT_MAX
    assert np.abs(split[..., 3] - one[..., 3]).max() <= 1e-3
    assert page.evaluate("() => window.atmos.gl.getError()") == 0
    assert page.errors == []


# The split draws against the one draw: the hardware's bilinear weights (SwiftShader's) against
# sky_view_bilinear's arithmetic, measured p99 3.8e-7, max 6.3e-7 (llvmpipe's, test_glsl_realtime: 1e-5);
# far below the ~2e-1 of a lost flag.
SPLIT_P99, SPLIT_MAX = 1e-5, 1e-5


@pytest.mark.parametrize("view", ["space", "near", "off_centre", "ground", "fisheye"])
def test_the_pages_scissor_box_is_atmos_gl_atmosphere_scissor(readback, view):
    """The page's port of atmos._gl.atmosphere_scissor (the box the split draws look up from space) gives its box,
    to a pixel, for the earth seen whole from 21 896 km, from 14 000 km (the atmosphere's cone fills more of the
    view), from 9 000 km looking past the planet (the box clipped at the image's edge), and None for the ground view
    and a fisheye (the whole image)."""
    from atmos import _gl

    earth = atmos.preset("earth")
    radius = float(earth.atmosphere_radius)
    if view in ("ground", "fisheye"):
        camera = atmos.example_scene("ground" if view == "ground" else "space", width=160, height=90).camera
        if view == "fisheye":
            camera = atmos.Camera(camera.position, camera.look_at, up=camera.up, fov_deg=180, width=160, height=90,
                                  projection="fisheye")
    else:
        position = {"space": [0.0, 3000.0, 21896.0], "near": [0.0, 3000.0, 14000.0]}.get(view, [0.0, 3000.0, 8500.0])
        look_at = [0.0, 0.0, 0.0] if view != "off_centre" else [4000.0, 1000.0, 0.0]
        camera = atmos.Camera(position, look_at, up=[0, 1, 0], fov_deg=60, width=160, height=90)
    expected = _gl.atmosphere_scissor(camera, radius)
    got = readback.page.evaluate("a => window.atmos.atmosphereScissor(a.camera, a.radius)",
                                 {"camera": camera.to_dict(), "radius": radius})
    print(f"scissor {view}: page {got}, atmos._gl {expected}")
    if expected is None:
        assert got is None
    else:
        assert view != "off_centre" or expected[0] + expected[2] == 160 or expected[0] == 0  # clipped by the image
        assert got is not None and np.abs(np.subtract(got, expected)).max() <= 1


# Sky-view passes drawn by one frame (in one task, so that no animation frame runs in between).
SKY_VIEW_PASSES_IN_A_FRAME = "() => { const n = window.atmos.skyViewDraws(); window.atmos.draw(); return window.atmos.skyViewDraws() - n; }"


def test_render_mode_control_defaults_to_real_time_and_switches(browser, server):
    """The render select offers real time (tables, the default: the faster in split draws on SwiftShader,
    docs/viewer.md) and the reference (direct); on SwiftShader, a CPU rasteriser, real time opens in the split draws
    where the sky-view textures can be filtered, and the box is disabled in the reference; real time draws the
    sky-view pass every frame and runs the table passes only when a parameter changes, not when the sun moves;
    switching to direct stops the sky-view pass, enables the step and quadrature controls and draws an image close to
    the real-time one but not the same, with no GL or console error (on a 240×135 page)."""
    from atmos._glsl import REALTIME_TABLES

    page = open_viewer(browser, server.url, width=240, height=135)
    options = page.eval_on_selector_all("#render option", "os => os.map(o => [o.value, o.textContent])")
    assert options == [["direct", "reference (direct)"], ["tables", "real time (tables)"]]
    assert page.input_value("#render") == "tables"
    assert page.is_disabled("#view_steps") and page.is_disabled("#quadrature")
    split = page.evaluate("() => window.atmos.splitDraws")
    assert page.is_enabled("#split_draws") == split and page.is_checked("#split_draws") == split
    page.select_option("#render", "direct")
    assert page.is_disabled("#split_draws")
    page.select_option("#render", "tables")
    single_builds = 1 if REALTIME_TABLES["single"] else 0  # how many table builds single scattering needs
    canvas_pixels(page)
    assert page.evaluate("() => window.atmos.tableBuilds()") == single_builds
    page.evaluate("() => window.atmos.setView({sunAz: 30, sunEl: 20})")
    real_time = canvas_pixels(page)
    assert page.evaluate(SKY_VIEW_PASSES_IN_A_FRAME) == 1
    assert page.evaluate("() => window.atmos.benchmark(2)")["mode"] == "tables"

    page.select_option("#scattering", "multiple")
    canvas_pixels(page)
    builds = page.evaluate("() => window.atmos.tableBuilds()")
    assert builds == single_builds + 1  # the multiple-scattering tables, once
    page.evaluate("() => window.atmos.setView({sunAz: 40})")
    canvas_pixels(page)
    assert page.evaluate("() => window.atmos.tableBuilds()") == builds  # a sun move reuses them
    page.fill('input[name="K_R"]', "0.0004")
    canvas_pixels(page)
    assert page.evaluate("() => window.atmos.tableBuilds()") == builds + 1  # a parameter change rebuilds them
    page.fill('input[name="K_R"]', str(FIT_ATMOSPHERE["K_R"]))
    page.select_option("#scattering", "single")
    page.evaluate("() => window.atmos.setView({sunAz: 30})")

    page.select_option("#render", "direct")
    assert not page.is_disabled("#view_steps") and not page.is_disabled("#quadrature")
    direct = canvas_pixels(page)
    assert page.evaluate(SKY_VIEW_PASSES_IN_A_FRAME) == 0
    difference = np.abs(direct[..., :3].astype(int) - real_time[..., :3].astype(int))
    print(f"canvas real time vs direct 16x8: mean {difference.mean():.2f}, max {difference.max()} (8-bit sRGB)")
    assert 0 < difference.max() and difference.mean() < 4  # the same sky, drawn by other passes
    page.select_option("#render", "tables")
    assert np.array_equal(canvas_pixels(page), real_time)  # back to the same real-time frame
    assert page.evaluate("() => window.atmos.gl.getError()") == 0
    assert page.errors == []
    page.close()
