"""Frame time of the generated GLSL shader against view and sun step counts, on three backends.

The scene is the reference framing of ``render_speed.py``: the earth preset seen from
(0, 0, 21 896) km, looking at the centre, up (0, 1, 0), 45° vertical field of view,
1920×1080, sun (1, 0.3, 0.5); about a quarter of the pixels meet the atmosphere (the others
leave the shader at once). Backends (columns):

``llvmpipe``
    Mesa's CPU rasteriser through moderngl on EGL (``atmos._gl``, the ``glsl`` target), in
    this process; Mesa's EGL vendor library is chosen (``__EGL_VENDOR_LIBRARY_FILENAMES``,
    ``LIBGL_ALWAYS_SOFTWARE=1``) so that a machine with a GPU still measures llvmpipe here.
``SwiftShader``
    Debian's Chromium (``/usr/bin/chromium``, headless, ``--use-angle=swiftshader``) through
    Playwright, on a minimal WebGL2 page that compiles the generated ``webgl`` shader and
    draws it into two RGBA32F attachments, as the viewer does (in the tables mode after the
    sky-view pass into its three); each frame ends with a 1-pixel ``readPixels``, which waits
    for the draw. The loop runs in the page (no round trip per frame).
``GPU``
    moderngl on EGL with NVIDIA's EGL vendor library, in a child process (EGL picks its
    vendor once per process); ``n/a`` where the machine has none. GL_RENDERER says which.

Rows: the shader mode (``direct`` marches every pixel; ``tables``, where
``atmos._gl.render_glsl`` has it, is the real-time mode: a sky-view pass and a lookup per
pixel, whose step counts are fixed), the quadrature and the view × sun steps. Each cell
(:func:`measure_cell`): a probe at an eighth of the width and height predicts the full frame;
the cell is timed at the largest of 1/8, 1/4, 1/2 and the full size whose frame fits in
``--cell-seconds``, one untimed frame and then about ``--cell-seconds`` worth (1 to 20), and
scaled to the full size by the pixel count (marked ``≈ … @W×H``; frame time is proportional to
the pixels, as the line "scaling check" under the table shows for the cells timed at both);
the median milliseconds per frame and frames per second. The tables mode's sky-view pass has
a fixed size: llvmpipe and the GPU time its cells at the full size; the page times the pass
alone and adds the image pass, timed as a direct cell (:func:`tables_cell`). A second table gives each program's
first call (compile, link, one untimed draw at the probe size; llvmpipe and GPU: with the
read-back): the shaders carry the gauss rules as constant arrays, and SwiftShader's compile
time is what such arrays cost. Mesa's and NVIDIA's shader disk caches are off, so that this
is a compile each run.

    python benchmarks/glsl_speed.py [--width 1920 --height 1080] [--cell-seconds 1.0]
                                    [--backends llvmpipe,swiftshader,gpu] [--smoke]

The default run takes under a minute on two idle cores (``--smoke``: a 192×108 image, one
step count per quadrature).
"""

from __future__ import annotations

import argparse
import functools
import glob
import inspect
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

#: (quadrature, view steps, sun steps) of the direct mode; each quadrature is its own program.
STEPS = (("midpoint", 8, 4), ("midpoint", 16, 8), ("midpoint", 32, 16), ("gauss", 8, 4), ("gauss", 16, 8),
         ("gauss", 32, 16))
SMOKE_STEPS = (("midpoint", 8, 4), ("gauss", 8, 4))
BACKENDS = ("llvmpipe", "swiftshader", "gpu")
BACKEND_TITLES = {"llvmpipe": "llvmpipe", "swiftshader": "SwiftShader", "gpu": "GPU"}
MAX_FRAMES = 20
#: Divisors of the width and height a direct-mode cell may be timed at (measure_cell), smallest image first.
LADDER = (8, 4, 2, 1)
#: The smallest viewport of the ladder [pixels]: below it a frame's fixed costs (the draw call, the clear, the
#: wait) are no longer negligible, and scaling by the pixel count would overestimate.
MIN_LADDER_PIXELS = 20_000

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
MESA_EGL = "/usr/share/glvnd/egl_vendor.d/50_mesa.json"
NVIDIA_EGL = ("/usr/share/glvnd/egl_vendor.d/10_nvidia.json", "/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json",
              "/etc/glvnd/egl_vendor.d/10_nvidia.json")


def _modes() -> tuple[str, ...]:
    """The shader modes this checkout's GL backend renders (``tables`` once it exists)."""
    from atmos import _gl, _glsl

    if "mode" in inspect.signature(_gl.render_glsl).parameters:
        return tuple(getattr(_glsl, "SHADER_MODES", ("direct",)))
    return ("direct",)


def rows(smoke: bool) -> list[dict]:
    """The table's rows: the direct mode at each step count, then one row per other mode."""
    from atmos import _glsl

    out = [{"mode": "direct", "quadrature": q, "view_steps": v, "sun_steps": s, "steps": f"{v}×{s}"}
           for q, v, s in (SMOKE_STEPS if smoke else STEPS)]
    for mode in _modes():
        if mode == "direct":
            continue
        size, cells = getattr(_glsl, "SKY_VIEW_SIZE", None), getattr(_glsl, "SKY_VIEW_STEPS", None)
        steps = f"sky view {size[0]}×{size[1]}, {cells} cells" if size and cells else "fixed"
        out.append({"mode": mode, "quadrature": "—", "view_steps": 16, "sun_steps": 8, "steps": steps})
    return out


@functools.cache
def scene(width: int, height: int):
    """The earth preset and the space view at a size (the same framing at every size)."""
    import atmos

    atmosphere = atmos.preset("earth")
    # The reference report's framing (disc ~800 px across at 1080p): atmos.example_scene("space").
    return atmosphere, atmos.example_scene("space", width=width, height=height, atmosphere=atmosphere)


def pixels(size) -> int:
    return int(size[0]) * int(size[1])


def ladder(width: int, height: int) -> list[tuple[int, int]]:
    """The viewports a cell may be timed at, smallest first: the image's size divided by
    :data:`LADDER`'s divisors, of at least :data:`MIN_LADDER_PIXELS` (the same framing: the camera's
    uniforms do not depend on the size)."""
    sizes = []
    for divisor in LADDER:
        size = (max(1, round(width / divisor)), max(1, round(height / divisor)))
        if size not in sizes and (pixels(size) >= MIN_LADDER_PIXELS or divisor == 1):
            sizes.append(size)
    return sizes


def measure_cell(render, width: int, height: int, cell_s: float, scalable: bool) -> dict:
    """One cell's frame times [s], as at ``width``×``height``.

    ``render(size, frames)`` draws one untimed frame and then ``frames`` timed ones at ``size``
    and returns ``(their seconds, the call's wall seconds)``. A direct-mode cell (``scalable``)
    first draws at the smallest size of :func:`ladder`; from that it predicts the full frame
    (frame time ∝ pixels: the fragment shader is the whole cost) and times the largest size
    whose frame fits in ``cell_s``, about ``cell_s`` worth of frames (1 to MAX_FRAMES), scaled by
    the pixel ratio. Timing the full size only would take minutes for gauss on SwiftShader
    (~20 s a frame). The tables mode's sky-view pass is a fixed cost: always the full size.
    Returns ``{"times": [...], "size": [w, h], "probe_size": [w, h], "predicted": the probe's full
    frame [s], "first_s": the probe call's seconds beyond its timed frame}``.
    """
    sizes = ladder(width, height) if scalable else [(width, height)]
    full = pixels((width, height))
    probe_size = sizes[0]
    probe, probe_wall = render(probe_size, 1)
    predicted_full = probe[0] * full / pixels(probe_size)
    size = next((s for s in reversed(sizes) if predicted_full * pixels(s) / full <= cell_s), probe_size)
    predicted = predicted_full * pixels(size) / full
    frames = int(min(MAX_FRAMES, max(1, round(cell_s / max(predicted, 1e-4)))))
    if size == probe_size:
        times = probe + (render(size, frames - 1)[0] if frames > 1 else [])
    else:
        times = render(size, frames)[0]
    scale = full / pixels(size)
    return {"times": [t * scale for t in times], "size": list(size), "probe_size": list(probe_size),
            "predicted": predicted_full, "first_s": probe_wall - probe[0]}


def _gl_kwargs(row: dict) -> dict:
    kwargs = dict(view_steps=row["view_steps"], sun_steps=row["sun_steps"],
                  quadrature="midpoint" if row["quadrature"] == "—" else row["quadrature"], exact_fma=False)
    if row["mode"] != "direct":
        kwargs["mode"] = row["mode"]
    return kwargs


# -- moderngl on EGL (llvmpipe here, the GPU in a child process) ----------------------------------


def gl_cells(row_list: list[dict], width: int, height: int, cell_s: float) -> dict:
    """Per row, :func:`measure_cell` through atmos._gl on this process's EGL; the renderer string and
    each program's first-call seconds (compile, link, one untimed draw at the probe size and the
    image's read-back)."""
    from atmos import _gl

    info = _gl.gl_info()
    results, first = [], {}
    for row in row_list:
        kwargs = _gl_kwargs(row)

        def render(size, frames, kwargs=kwargs):
            atmosphere, sc = scene(*size)
            start = time.perf_counter()
            _, times = _gl.render_glsl(atmosphere, sc.camera, sc.sun_direction, timed_frames=frames, **kwargs)
            return times, time.perf_counter() - start

        program = f"{row['mode']} {row['quadrature']}"
        result = measure_cell(render, width, height, cell_s, row["mode"] == "direct")
        first.setdefault(program, result.pop("first_s"))
        results.append(result)
    return {"renderer": f"{info['GL_RENDERER']}, {info['GL_VERSION']}", "cells": results, "first": first}


def gpu_cells(row_list: list[dict], width: int, height: int, cell_s: float) -> dict:
    """gl_cells in a child process on NVIDIA's EGL vendor library, or why not."""
    vendor = next((path for path in NVIDIA_EGL if os.path.exists(path)), None)
    vendor = vendor or next(iter(glob.glob("/usr/share/glvnd/egl_vendor.d/*nvidia*.json")), None)
    if vendor is None:
        return {"error": "no NVIDIA EGL vendor library (10_nvidia.json)"}
    env = {**os.environ, "__EGL_VENDOR_LIBRARY_FILENAMES": vendor, "__GL_SHADER_DISK_CACHE": "0"}
    env.pop("LIBGL_ALWAYS_SOFTWARE", None)
    request = json.dumps({"rows": row_list, "width": width, "height": height, "cell_s": cell_s})
    result = subprocess.run([sys.executable, __file__, "--gl-worker", request], env=env, capture_output=True, text=True,
                            timeout=300)
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"the GPU child failed: {last[:200]}"}
    out = json.loads(result.stdout.strip().splitlines()[-1])
    if any(word in out["renderer"].lower() for word in ("llvmpipe", "softpipe", "swrast")):
        return {"error": f"EGL gave no GPU ({out['renderer']})"}
    return out


# -- SwiftShader: Chromium's WebGL2 -----------------------------------------------------------

_PAGE = """<!doctype html><canvas id="c" width="1" height="1"></canvas>
<script>
window.bench = {
  programs: {},
  // Compile and link a program, set its uniforms (those the compiler kept); seconds.
  program(key, vertex, fragment, uniforms) {
    const gl = this.gl || (this.gl = document.getElementById("c").getContext("webgl2"));
    if (!gl.getExtension("EXT_color_buffer_float")) throw new Error("EXT_color_buffer_float is not available");
    const start = performance.now();
    const shader = (kind, source) => {
      const s = gl.createShader(kind); gl.shaderSource(s, source); gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    const program = gl.createProgram();
    gl.attachShader(program, shader(gl.VERTEX_SHADER, vertex));
    gl.attachShader(program, shader(gl.FRAGMENT_SHADER, fragment));
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
    gl.useProgram(program);
    for (const [name, [kind, value]] of Object.entries(uniforms)) {
      const at = gl.getUniformLocation(program, name);
      if (at === null) continue;  // dropped by the compiler
      if (kind === "int") gl.uniform1i(at, value);
      else if (kind === "float") gl.uniform1f(at, value);
      else if (kind === "vec2") gl.uniform2fv(at, value);
      else gl.uniform3fv(at, value);
    }
    this.programs[key] = program;
    return (performance.now() - start) / 1000;
  },
  // RGBA32F attachments of a size (textures bound to units `first_unit`...).
  targets(count, width, height, first_unit) {
    const gl = this.gl, framebuffer = gl.createFramebuffer(), attachments = [];
    gl.bindFramebuffer(gl.FRAMEBUFFER, framebuffer);
    for (let k = 0; k < count; ++k) {
      const texture = gl.createTexture();
      gl.activeTexture(gl.TEXTURE0 + first_unit + k);
      gl.bindTexture(gl.TEXTURE_2D, texture);
      gl.texStorage2D(gl.TEXTURE_2D, 1, gl.RGBA32F, width, height);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0 + k, gl.TEXTURE_2D, texture, 0);
      attachments.push(gl.COLOR_ATTACHMENT0 + k);
    }
    gl.drawBuffers(attachments);
    if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) throw new Error("incomplete RGBA32F");
    gl.activeTexture(gl.TEXTURE0);
    return {framebuffer, width, height};
  },
  // Draw with program `image` into two RGBA32F attachments; with `sky`, its pass first, into
  // `count` attachments of `sky_size` read by `image` through the samplers `samplers` (units 1...).
  use(image, sky, sky_size, samplers) {
    const gl = this.gl;
    this.image = this.programs[image];
    this.sky = null;
    if (sky) {
      this.sky = {program: this.programs[sky], ...this.targets(samplers.length, sky_size[0], sky_size[1], 1)};
      gl.useProgram(this.image);
      samplers.forEach((name, k) => gl.uniform1i(gl.getUniformLocation(this.image, name), 1 + k));
    }
  },
  resize(width, height) {
    const gl = this.gl;
    if (this.size !== width + "x" + height) {
      this.main = this.targets(2, width, height, 4);
      this.size = width + "x" + height;
    }
    gl.useProgram(this.image);
    gl.uniform2fv(gl.getUniformLocation(this.image, "u_resolution"), [width, height]);
  },
  frame(with_sky = true) {
    const gl = this.gl, pixel = new Float32Array(4);
    if (this.sky && with_sky) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, this.sky.framebuffer);
      gl.viewport(0, 0, this.sky.width, this.sky.height);
      gl.useProgram(this.sky.program);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.main.framebuffer);
    gl.viewport(0, 0, this.main.width, this.main.height);
    gl.useProgram(this.image);
    gl.clearColor(0, 0, 0, 0); gl.clear(gl.COLOR_BUFFER_BIT);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.FLOAT, pixel);  // waits for the draw
  },
  steps(view, sun) {
    const gl = this.gl;
    gl.useProgram(this.image);
    gl.uniform1i(gl.getUniformLocation(this.image, "u_view_steps"), view);
    gl.uniform1i(gl.getUniformLocation(this.image, "u_sun_steps"), sun);
  },
  // One untimed frame at a size, then `frames` timed ones (without the sky-view pass: the image
  // pass alone, reading the sky-view table of the last frame).
  time(width, height, frames, with_sky = true) {
    this.resize(width, height);
    this.frame(with_sky);
    const times = [];
    for (let i = 0; i < frames; ++i) {
      const start = performance.now(); this.frame(with_sky); times.push((performance.now() - start) / 1000);
    }
    return times;
  },
  // The sky-view pass alone: `frames` timed draws, each ended by a 1-texel readPixels.
  time_sky(frames) {
    const gl = this.gl, pixel = new Float32Array(4), times = [];
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.sky.framebuffer);
    gl.viewport(0, 0, this.sky.width, this.sky.height);
    gl.useProgram(this.sky.program);
    for (let i = 0; i < frames; ++i) {
      const start = performance.now();
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.FLOAT, pixel);
      times.push((performance.now() - start) / 1000);
    }
    return times;
  },
  renderer() {
    const gl = this.gl, debug = gl.getExtension("WEBGL_debug_renderer_info");
    return gl.getParameter(debug ? debug.UNMASKED_RENDERER_WEBGL : gl.RENDERER);
  },
};
</script>"""


def _webgl_uniforms(atmosphere, sc) -> dict:
    """Every uniform of the webgl target but ``u_resolution`` (the page sets it) as [GLSL type,
    value]: the atmosphere's float32, the camera's."""
    import jax.numpy as jnp

    from atmos import _gl, _schema

    uniforms = {f"u_{p.key}": ["float" if p.shape == () else "vec3", np.asarray(getattr(atmosphere, p.key), np.float32)]
                for p in _schema.PARAMETERS}
    for name, value in _gl.camera_uniforms(sc.camera).items():
        uniforms[name] = ["int" if name == "u_projection" else "float" if value.shape == () else "vec3", value]
    sun = jnp.asarray(sc.sun_direction, jnp.float32)
    uniforms["u_sun_direction"] = ["vec3", np.asarray(sun / jnp.linalg.norm(sun), np.float32)]
    return {k: [kind, v.tolist()] for k, (kind, v) in uniforms.items()}


def _webgl_tables_simple() -> bool:
    """Whether the page can draw the tables mode: single scattering with no table pass before the
    sky-view pass (the table passes would need their own textures and uniforms on the page)."""
    from atmos import _glsl

    return hasattr(_glsl, "generate_sky_view_shader") and not getattr(_glsl, "REALTIME_TABLES", {}).get("single", ())


def tables_cell(page, render, width: int, height: int, cell_s: float) -> dict:
    """A tables-mode cell on the page: the sky-view pass timed alone (a fixed cost, ~1 frame of it and
    then about ``cell_s`` worth, 1 to MAX_FRAMES) plus the image pass timed as a direct-mode cell
    (:func:`measure_cell`, scaled by the pixels: at 1920×1080 a frame of both takes ~15 s here)."""
    first_wall = time.perf_counter()
    render(ladder(width, height)[0], 0, True)  # the first frame of both passes: their compile
    first_s = time.perf_counter() - first_wall
    sky = page.evaluate("n => window.bench.time_sky(n)", 1)
    frames = int(min(MAX_FRAMES, max(1, round(cell_s / max(sky[0], 1e-4)))))
    sky_s = statistics.median(sky + (page.evaluate("n => window.bench.time_sky(n)", frames - 1) if frames > 1 else []))
    image = measure_cell(render, width, height, cell_s, True)
    return {**image, "times": [t + sky_s for t in image["times"]], "predicted": image["predicted"] + sky_s,
            "sky_s": sky_s, "first_s": first_s}


def swiftshader_cells(row_list: list[dict], width: int, height: int, cell_s: float) -> dict:
    """Per row, :func:`measure_cell` on SwiftShader in headless Chromium (None where the page cannot
    draw the mode), or why not."""
    if not Path(CHROMIUM).exists():
        return {"error": f"no {CHROMIUM}"}
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return {"error": "no playwright"}
    from atmos import _gl, _glsl
    from atmos._integrator import SCATTERINGS, glsl_scheme_index

    atmosphere, sc = scene(width, height)
    uniforms = _webgl_uniforms(atmosphere, sc)
    vertex = _gl._VERTEX_VERSION["webgl"] + _gl._VERTEX_SHADER
    single = f"ATMOS_SCATTERING {SCATTERINGS.index('single')}"
    results, first, current = [], {}, None
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page()
            page.set_content(_PAGE)

            def compile_program(key, fragment):
                return page.evaluate("([k, v, f, u]) => window.bench.program(k, v, f, u)", [key, vertex, fragment, uniforms])

            for row in row_list:
                program = f"{row['mode']} {row['quadrature']}"
                if row["mode"] != "direct" and not (row["mode"] == "tables" and _webgl_tables_simple()):
                    results.append(None)
                    continue
                if program != current:  # compile (and, below, the first draw) counted as the program's first call
                    if row["mode"] == "direct":
                        defines = [f"ATMOS_QUADRATURE {glsl_scheme_index(row['quadrature'])}", single]
                        seconds = compile_program(program, _glsl.with_defines(_glsl.generate_shader("webgl"), *defines))
                        page.evaluate("k => window.bench.use(k, null, null, [])", program)
                    else:
                        fragment = _glsl.generate_shader("webgl", mode="tables")
                        sky = _glsl.generate_sky_view_shader("webgl")
                        fragment, sky = _glsl.with_defines(fragment, single), _glsl.with_defines(sky, single)
                        seconds = compile_program(program, fragment) + compile_program("sky view", sky)
                        page.evaluate("([k, s, size, names]) => window.bench.use(k, s, size, names)",
                                      [program, "sky view", list(_glsl.SKY_VIEW_SIZE), list(_glsl.SKY_VIEW_TEXTURES)])
                    current = program
                page.evaluate("([v, s]) => window.bench.steps(v, s)", [row["view_steps"], row["sun_steps"]])

                def render(size, frames, with_sky=False):
                    start = time.perf_counter()
                    times = page.evaluate("([w, h, n, sky]) => window.bench.time(w, h, n, sky)",
                                          [size[0], size[1], frames, with_sky])
                    return times, time.perf_counter() - start

                if row["mode"] == "direct":
                    result = measure_cell(render, width, height, cell_s, True)
                else:
                    result = tables_cell(page, render, width, height, cell_s)
                first.setdefault(program, seconds + result.pop("first_s"))
                results.append(result)
            renderer = page.evaluate("() => window.bench.renderer()")
            version = browser.version
        finally:
            browser.close()
    return {"renderer": f"{renderer}, Chromium {version}", "cells": results, "first": first}


# -- the report -------------------------------------------------------------------------------


def cell(result: dict | None, width: int, height: int) -> str:
    """``median ms (fps)``, marked ``≈ … @W×H`` where timed at a smaller size and scaled."""
    if not result or not result["times"]:
        return "—"
    median = statistics.median(result["times"])
    text = f"{1e3 * median:.1f} ({1 / median:.2f})"
    return text if tuple(result["size"]) == (width, height) else f"≈{text} @{result['size'][0]}×{result['size'][1]}"


def scaling_check(cells: list) -> str:
    """The probe's prediction over the scaled median, for the cells timed at a larger size than the probe's."""
    ratios = [c["predicted"] / statistics.median(c["times"]) for c in cells
              if c and c["size"] != c["probe_size"] and c["times"]]
    if not ratios:
        return "no cell timed beyond its probe"
    return f"probe-predicted / timed frame {min(ratios):.2f}–{max(ratios):.2f} over {len(ratios)} cells"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--cell-seconds", type=float, default=1.0,
                        help="timed seconds per cell, roughly (1 to 20 frames at the largest size that fits)")
    parser.add_argument("--backends", default=",".join(BACKENDS), help="comma-separated, of " + ", ".join(BACKENDS))
    parser.add_argument("--smoke", action="store_true", help="192×108, one step count per quadrature, short cells")
    parser.add_argument("--gl-worker", help=argparse.SUPPRESS)  # the GPU child: JSON request in, JSON result out
    args = parser.parse_args(argv)
    if args.gl_worker:
        request = json.loads(args.gl_worker)
        print(json.dumps(gl_cells(request["rows"], request["width"], request["height"], request["cell_s"])))
        return
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    unknown = sorted(set(backends) - set(BACKENDS))
    if unknown:
        parser.error(f"unknown backend(s) {', '.join(unknown)} (known: {', '.join(BACKENDS)})")
    if args.smoke:
        args.width, args.height, args.cell_seconds = 192, 108, 0.2

    # llvmpipe in this process: Mesa's EGL alone, in software, before any context exists; no shader
    # disk cache (the first-call table is a compile, not a cache read).
    if os.path.exists(MESA_EGL):
        os.environ["__EGL_VENDOR_LIBRARY_FILENAMES"] = MESA_EGL
    os.environ["LIBGL_ALWAYS_SOFTWARE"] = "1"
    os.environ["MESA_SHADER_CACHE_DISABLE"] = "true"
    import atmos

    row_list = rows(args.smoke)
    load_at_start, wall = load_avg(), time.perf_counter()
    measured = {}
    for backend in backends:
        try:
            if backend == "llvmpipe":
                measured[backend] = gl_cells(row_list, args.width, args.height, args.cell_seconds)
            elif backend == "swiftshader":
                measured[backend] = swiftshader_cells(row_list, args.width, args.height, args.cell_seconds)
            else:
                measured[backend] = gpu_cells(row_list, args.width, args.height, args.cell_seconds)
        except Exception as e:  # a backend that cannot run is a column of n/a, not a failed benchmark
            measured[backend] = {"error": f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200] if str(e).strip() else ''}"}

    atmosphere, sc = scene(args.width, args.height)
    _, directions = atmos.camera_rays(sc.camera)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(sc.camera.position, dtype=np.float64)
    b = d @ o
    n_all = d.shape[0]
    n_hit = int(np.sum((b < 0) & (o @ o - b * b < float(atmosphere.atmosphere_radius) ** 2)))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} GLSL frame time — {cpu_model()}")
    print(f"# nproc {cores}, python {platform.python_version()}, git {git_revision()}, "
          f"load average {load_at_start} at start, {load_avg()} at the end ({time.perf_counter() - wall:.0f} s)")
    for backend in backends:
        m = measured[backend]
        print(f"# {BACKEND_TITLES[backend]}: " + (m["renderer"] if "renderer" in m else f"n/a ({m['error']})"))
    print(f"# {args.width}×{args.height} space view = {n_all:,} pixels, {n_hit:,} meet the atmosphere "
          f"({100 * n_hit / n_all:.1f}%); RGBA32F ×2; median ms per frame (fps) over 1–{MAX_FRAMES} frames "
          f"(~{args.cell_seconds:g} s) after 1 untimed; ≈ … @W×H: timed at W×H and scaled by the pixel count")
    print()
    shown = [b for b in backends if "cells" in measured[b]]
    header = ("mode", "quadrature", "view×sun steps", *(f"{BACKEND_TITLES[b]} ms (fps)" for b in shown))
    print("| " + " | ".join(header) + " |")
    print("|:---|:---|---:|" + "|".join("---:" for _ in shown) + "|")
    for i, row in enumerate(row_list):
        cells = [cell(measured[b]["cells"][i], args.width, args.height) for b in shown]
        print("| " + " | ".join([row["mode"], row["quadrature"], row["steps"], *cells]) + " |")
    print()
    programs = sorted({key for b in shown for key in measured[b]["first"]})
    print("| program (mode, quadrature) | " + " | ".join(f"{BACKEND_TITLES[b]} first call s" for b in shown) + " |")
    print("|:---|" + "|".join("---:" for _ in shown) + "|")
    for key in programs:
        values = [measured[b]["first"].get(key) for b in shown]
        print(f"| {key} | " + " | ".join("—" if v is None else f"{v:.2f}" for v in values) + " |")
    print()
    for b in shown:
        print(f"# Scaling check, {BACKEND_TITLES[b]}: {scaling_check(measured[b]['cells'])}.")
        for row, result in zip(row_list, measured[b]["cells"]):
            if result and "sky_s" in result:
                print(f"# {BACKEND_TITLES[b]}, {row['mode']}: the sky-view pass timed alone ({1e3 * result['sky_s']:.1f} ms) "
                      "plus the image pass timed and scaled as a direct cell.")
    print("# First call: compile, link and one untimed draw at the probe size (llvmpipe/GPU: with the image's "
          "read-back). Each timed frame: clear, one full-screen triangle (tables: after the sky-view pass), then "
          "ctx.finish() (moderngl) or a 1-pixel readPixels (WebGL).")


if __name__ == "__main__":
    main()
