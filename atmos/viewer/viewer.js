// atmos viewer, the page (the last of its three scripts, after webgl.js and render.js): it fetches
// the generated shaders, /schema.json and /params.json, holds the parameters and the view's state
// (space or ground camera, sun, render mode, steps, quadrature, scattering, projection), runs the
// frame loop (render.js's atmosphere pass and display onto the canvas) with its FPS read-out, handles
// the mouse (orbit or look around, zoom) and exposes window.atmos, the page's API (also the tests').
// Controls are generated from /schema.json: a scalar's number input is named "<key>", an RGB
// row has three number inputs named "<key>[0]", "<key>[1]", "<key>[2]".
"use strict";

(function () {
  const { sub, norm, unit, PROJECTIONS, cameraBasis, atmosphereScissor, cpuRasteriser } = window.atmosWebGL;
  const { createRenderer } = window.atmosRenderer;

  const $ = (id) => document.getElementById(id);
  const status = (text) => { $("status").textContent = text; };
  const DEG = Math.PI / 180;

  function checkValue(p, x) {
    if (typeof x !== "number" || !Number.isFinite(x)) return "must be a finite number";
    const b = p.bounds;
    if (b.lower !== null && (b.lower_open ? x <= b.lower : x < b.lower)) return `must be in ${p.bounds_text}`;
    if (b.upper !== null && (b.upper_open ? x >= b.upper : x > b.upper)) return `must be in ${p.bounds_text}`;
    return null;
  }

  async function fetchOk(path, kind) {
    const response = await fetch(path, { cache: "no-store" });
    if (!response.ok) throw new Error(`GET ${path}: ${response.status}`);
    return kind === "json" ? response.json() : response.text();
  }

  async function main() {
    const [schema, data, shaderSource, realtimeSource, skyViewSource, skyViewCellsSource, tilesSource,
      tilesVertexSource] = await Promise.all([
      fetchOk("schema.json", "json"), fetchOk("params.json", "json"), fetchOk("shader.frag", "text"),
      fetchOk("realtime.frag", "text"), fetchOk("sky_view.frag", "text"), fetchOk("sky_view_cells.frag", "text"),
      fetchOk("direct_tiles.frag", "text"), fetchOk("direct_tiles.vert", "text"),
    ]);
    // atmos._glsl.TABLE_PASSES, in the order they run (params.json lists them).
    const TABLES = data.table_passes ?? ["transmittance", "mie_moments", "multiple", "irradiance"];
    const tableSources = await Promise.all(TABLES.map((name) => fetchOk(`${name}.frag`, "text")));
    const canvas = $("view");
    const gl = canvas.getContext("webgl2", { antialias: false, depth: false, preserveDrawingBuffer: true });
    if (!gl) throw new Error("WebGL2 is not available");
    // atmos._glsl.SHADER_MODES: "direct" (/shader.frag) and "tables" (/realtime.frag).
    const MODES = data.shader_modes ?? ["direct", "tables"];
    const MODE_LABELS = { tables: "real time (tables)", direct: "reference (direct)" };

    // ---- state -------------------------------------------------------------------------
    const byKey = new Map(schema.map((p) => [p.key, p]));
    const quadratures = data.quadratures ?? ["midpoint"];  // ATMOS_QUADRATURE order
    const scatterings = data.scatterings ?? ["single", "multiple"];  // ATMOS_SCATTERING order
    const params = {};
    for (const p of schema) {
      const v = data.atmosphere[p.key] ?? p.default;
      params[p.key] = Array.isArray(v) ? v.slice() : v;
    }
    // The passes (render.js) read params at each draw: it is edited in place, never replaced.
    const renderer = createRenderer(gl, { schema, params, data, tablePasses: TABLES, scatterings, sources: {
      shader: shaderSource, realtime: realtimeSource, skyView: skyViewSource, skyViewCells: skyViewCellsSource,
      directTiles: tilesSource, directTilesVertex: tilesVertexSource, tables: tableSources } });
    const { FLOAT_NAME, SPLIT_DRAWS, skyViewSize, makeTarget, drawSkyView, invalidateTables } = renderer;
    const radius = (key) => params[key];
    const state = {
      // An index into MODES: real time (tables), the faster on a GPU and, in split draws, on SwiftShader
      // at 1280×720 and on the ground at 480×270 (docs/viewer.md, "Render modes"), unless the server offers
      // only the reference.
      render: Math.max(0, MODES.indexOf("tables")),
      mode: "space", exposure: 1, viewSteps: data.view_steps ?? 16, sunSteps: data.sun_steps ?? 8,
      quadrature: Math.max(0, quadratures.indexOf(data.quadrature ?? quadratures[0])),
      scattering: Math.max(0, scatterings.indexOf(data.scattering ?? scatterings[0])),
      space: { az: 0, el: 0, dist: 21896 * radius("planet_radius") / 6360, fov: 45 },
      ground: { yaw: Math.PI / 2, pitch: 0.15, alt: 0.5, fov: 70 },
      sunAz: 0, sunEl: 0,
      // An index into PROJECTIONS; a fisheye has its own field of view (180: all-sky).
      projection: 0, fisheyeFov: 180,
      // Real time as the split draws (the "split draws" box, where the sky-view textures are
      // filterable) or the one draw: the split draws on a CPU rasteriser (SwiftShader, llvmpipe: there a
      // branch costs every pixel, and the one draw is 2-4x slower, docs/viewer.md), the one draw on a GPU
      // (realtime.glsl's choice: there the branch costs only the pixels that take it).
      splitDraws: cpuRasteriser(gl),
    };
    const sun0 = unit(data.sun_direction ?? [1, 0.3, 0.5]);
    state.sunAz = Math.atan2(sun0[0], sun0[2]) / DEG;
    state.sunEl = Math.asin(Math.max(-1, Math.min(1, sun0[1]))) / DEG;
    if (data.camera) {
      const c = data.camera;
      state.projection = Math.max(0, PROJECTIONS.indexOf(c.projection ?? "pinhole"));
      if (state.projection === 1) state.fisheyeFov = c.fov_deg;
      const r = norm(c.position);
      if (r < radius("atmosphere_radius")) {
        const f = unit(sub(c.look_at, c.position));
        state.mode = "ground";
        state.ground = { yaw: Math.atan2(f[1], f[0]), pitch: Math.asin(f[2]), alt: Math.max(0.001, r - radius("planet_radius")), fov: c.fov_deg };
      } else {
        state.space = { az: Math.atan2(c.position[0], c.position[2]), el: Math.asin(c.position[1] / r), dist: r, fov: c.fov_deg };
      }
    }

    function viewCamera() {
      if (state.mode === "space") {
        const s = state.space;
        const position = [s.dist * Math.cos(s.el) * Math.sin(s.az), s.dist * Math.sin(s.el), s.dist * Math.cos(s.el) * Math.cos(s.az)];
        return { position, look_at: [0, 0, 0], up: [0, 1, 0], fov_deg: viewFov(s.fov), projection: PROJECTIONS[state.projection] };
      }
      const g = state.ground;
      const position = [0, 0, radius("planet_radius") + g.alt];
      const f = [Math.cos(g.pitch) * Math.cos(g.yaw), Math.cos(g.pitch) * Math.sin(g.yaw), Math.sin(g.pitch)];
      return { position, look_at: [position[0] + f[0], position[1] + f[1], position[2] + f[2]], up: [0, 0, 1],
        fov_deg: viewFov(g.fov), projection: PROJECTIONS[state.projection] };
    }
    function viewFov(pinholeFov) { return state.projection === 1 ? state.fisheyeFov : pinholeFov; }

    function sunDirection() {
      const a = state.sunAz * DEG, e = state.sunEl * DEG;
      return [Math.cos(e) * Math.sin(a), Math.sin(e), Math.cos(e) * Math.cos(a)];
    }

    // ---- rendering -----------------------------------------------------------------------
    // render.js's pass 1, by default with the page's current choices.
    function drawAtmosphere(target, cam, sun, viewSteps, sunSteps, quadrature = state.quadrature,
                            scattering = state.scattering, mode = MODES[state.render], skyViewPass = true,
                            splitDraws = state.splitDraws) {
      return renderer.drawAtmosphere(target, cam, sun, viewSteps, sunSteps, quadrature, scattering, mode, skyViewPass,
        splitDraws);
    }

    let screen = null;
    function drawFrame() {
      const width = Math.max(1, canvas.clientWidth | 0), height = Math.max(1, canvas.clientHeight | 0);
      if (canvas.width !== width || canvas.height !== height) { canvas.width = width; canvas.height = height; }
      if (!screen || screen.width !== width || screen.height !== height) {
        if (screen) screen.free();
        screen = makeTarget(width, height);
      }
      const sun = sunDirection();
      const basis = drawAtmosphere(screen, viewCamera(), sun, state.viewSteps, state.sunSteps);
      renderer.display(screen, basis, width, height, sun, state.exposure);
    }

    // ---- frame loop and FPS ---------------------------------------------------------------
    let dirty = true;
    const frameTimes = [];
    let lastFrameMs = 0;
    let frameCount = 0;
    const syncPixel = new Uint8Array(4);
    function invalidate() { dirty = true; }
    function loop() {
      if (dirty || $("continuous").checked) {
        dirty = false;
        frameCount += 1;
        const t0 = performance.now();
        try {
          drawFrame();
          gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, syncPixel);  // wait for the GPU: honest timings
        } catch (e) { status(String(e.message || e)); throw e; }
        const now = performance.now();
        lastFrameMs = now - t0;
        frameTimes.push(now);
        while (frameTimes.length && frameTimes[0] < now - 1000) frameTimes.shift();
        const fps = frameTimes.length >= 2 ? (frameTimes.length - 1) * 1000 / (now - frameTimes[0]) : 1000 / Math.max(lastFrameMs, 0.001);
        $("fps").textContent = `${fps.toFixed(1)} fps (${lastFrameMs.toFixed(0)} ms)`;
      }
      requestAnimationFrame(loop);
    }

    // ---- controls -------------------------------------------------------------------------
    const inputs = new Map();  // key -> [{number, slider}] per component
    function crossCheck() {
      return params.atmosphere_radius > params.planet_radius ? null : "atmosphere_radius must exceed planet_radius";
    }
    function showValue(key) {
      const p = byKey.get(key);
      const values = p.size === 1 ? [params[key]] : params[key];
      inputs.get(key).forEach((c, i) => {
        c.number.value = String(values[i]);
        c.number.classList.remove("invalid");
        if (c.slider) c.slider.value = String(values[i]);
      });
    }
    function setComponent(p, i, x, source) {
      const problem = checkValue(p, x);
      const c = inputs.get(p.key)[i];
      if (problem) { c.number.classList.add("invalid"); status(`${p.key}: ${problem}`); return; }
      c.number.classList.remove("invalid");
      if (p.size === 1) params[p.key] = x; else params[p.key][i] = x;
      invalidateTables();
      if (source === "slider") c.number.value = String(x); else if (c.slider) c.slider.value = String(x);
      status(crossCheck() || "");
      invalidate();
    }
    const panel = $("parameters");
    for (const p of schema) {
      const box = document.createElement("div");
      box.className = "param";
      box.dataset.key = p.key;
      const label = document.createElement("div");
      label.innerHTML = "<span class=name></span> <span class=unit></span>";
      label.querySelector(".name").textContent = p.key;
      label.querySelector(".unit").textContent = p.unit === "–" ? "" : `[${p.unit}]`;
      const desc = document.createElement("div");
      desc.className = "desc";
      desc.textContent = `${p.description}; valid ${p.bounds_text}`;
      box.append(label);
      const controls = [];
      for (let i = 0; i < p.size; i++) {
        const row = document.createElement("label");
        row.className = "inputs";
        const number = document.createElement("input");
        number.type = "number";
        number.step = "any";
        number.name = p.size === 1 ? p.key : `${p.key}[${i}]`;
        number.title = `${p.key}${p.size === 1 ? "" : ` [${"RGB"[i]}]`}`;
        const slider = document.createElement("input");
        slider.type = "range";
        slider.min = String(p.slider[0]);
        slider.max = String(p.slider[1]);
        slider.step = "any";
        slider.dataset.key = number.name;
        slider.tabIndex = -1;
        if (p.size > 1) row.append("RGB"[i]);
        row.append(number, slider);
        box.append(row);
        number.addEventListener("input", () => setComponent(p, i, number.value.trim() === "" ? NaN : Number(number.value), "number"));
        slider.addEventListener("input", () => setComponent(p, i, Number(slider.value), "slider"));
        controls.push({ number, slider });
      }
      box.append(desc);
      panel.append(box);
      inputs.set(p.key, controls);
      showValue(p.key);
    }

    const mode = $("mode"), sunAz = $("sun_azimuth"), sunEl = $("sun_elevation");
    const exposure = $("exposure"), viewSteps = $("view_steps"), sunSteps = $("sun_steps");
    // The render mode: real time (tables) or the reference (direct); the step counts and the
    // quadrature apply to the direct march only, so they are disabled in real time.
    const render = $("render");
    for (const name of MODES) render.append(new Option(MODE_LABELS[name] ?? name, name));
    function showRenderMode() {
      render.value = MODES[state.render];
      const direct = MODES[state.render] === "direct";
      for (const input of [viewSteps, sunSteps, quadrature]) input.disabled = !direct;
      splitDraws.disabled = direct || !SPLIT_DRAWS;
      splitDraws.checked = state.splitDraws && SPLIT_DRAWS;
    }
    const splitDraws = $("split_draws");
    splitDraws.addEventListener("change", () => { state.splitDraws = splitDraws.checked; invalidate(); });
    render.addEventListener("change", () => { state.render = MODES.indexOf(render.value); showRenderMode(); invalidate(); });
    const quadrature = $("quadrature");
    for (const name of quadratures) quadrature.append(new Option(name, name));
    quadrature.value = quadratures[state.quadrature];
    quadrature.addEventListener("change", () => { state.quadrature = quadratures.indexOf(quadrature.value); invalidate(); });
    const scattering = $("scattering");
    for (const name of scatterings) scattering.append(new Option(name, name));
    scattering.value = scatterings[state.scattering];
    scattering.addEventListener("change", () => { state.scattering = scatterings.indexOf(scattering.value); invalidate(); });
    const projection = $("projection");
    for (const name of PROJECTIONS) projection.append(new Option(name, name));
    projection.value = PROJECTIONS[state.projection];
    projection.addEventListener("change", () => { state.projection = PROJECTIONS.indexOf(projection.value); invalidate(); });
    showRenderMode();
    mode.value = state.mode;
    sunAz.value = String(state.sunAz);
    sunEl.value = String(state.sunEl);
    exposure.value = String(state.exposure);
    viewSteps.value = String(state.viewSteps);
    sunSteps.value = String(state.sunSteps);
    mode.addEventListener("change", () => { state.mode = mode.value; invalidate(); });
    sunAz.addEventListener("input", () => { state.sunAz = Number(sunAz.value); invalidate(); });
    sunEl.addEventListener("input", () => { state.sunEl = Number(sunEl.value); invalidate(); });
    exposure.addEventListener("input", () => {
      const x = Number(exposure.value);
      const ok = exposure.value !== "" && Number.isFinite(x) && x >= 0;
      exposure.classList.toggle("invalid", !ok);
      if (ok) { state.exposure = x; invalidate(); }
    });
    function stepsInput(input, max, key) {
      input.addEventListener("input", () => {
        const n = Number(input.value);
        const ok = Number.isInteger(n) && n >= 1 && n <= max;
        input.classList.toggle("invalid", !ok);
        if (ok) { state[key] = n; invalidate(); }
      });
    }
    stepsInput(viewSteps, 512, "viewSteps");
    stepsInput(sunSteps, 256, "sunSteps");

    // Mouse: drag orbits (space) or looks around (ground); the wheel zooms.
    let drag = null;
    canvas.addEventListener("pointerdown", (e) => { drag = { x: e.clientX, y: e.clientY }; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag = { x: e.clientX, y: e.clientY };
      if (state.mode === "space") {
        state.space.az -= dx * 0.005;
        state.space.el = Math.max(-1.55, Math.min(1.55, state.space.el + dy * 0.005));
      } else {
        state.ground.yaw -= dx * 0.003;
        state.ground.pitch = Math.max(-1.5, Math.min(1.5, state.ground.pitch + dy * 0.003));
      }
      invalidate();
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      const k = Math.exp(e.deltaY * 0.001);
      if (state.projection === 1) {
        state.fisheyeFov = Math.max(10, Math.min(360, state.fisheyeFov * k));
      } else if (state.mode === "space") {
        const lo = radius("planet_radius") * 1.0002, hi = radius("atmosphere_radius") * 50;
        state.space.dist = Math.max(lo, Math.min(hi, state.space.dist * k));
      } else {
        state.ground.fov = Math.max(5, Math.min(150, state.ground.fov * k));
      }
      invalidate();
    }, { passive: false });
    window.addEventListener("resize", invalidate);

    // ---- the page's API (also used by the tests) ------------------------------------------
    function getParams() {
      const out = {};
      for (const p of schema) out[p.key] = p.size === 1 ? params[p.key] : params[p.key].slice();
      return out;
    }
    function setParams(obj) {
      for (const [key, value] of Object.entries(obj)) {
        const p = byKey.get(key);
        if (!p) throw new Error(`${key} is not a parameter`);
        const values = p.size === 1 ? [value] : (Array.isArray(value) ? value : [value, value, value]);
        if (values.length !== p.size) throw new Error(`${key} needs ${p.size} values`);
        values.forEach((x) => { const problem = checkValue(p, x); if (problem) throw new Error(`${key}: ${problem}`); });
      }
      for (const [key, value] of Object.entries(obj)) {
        const p = byKey.get(key);
        params[key] = p.size === 1 ? value : (Array.isArray(value) ? value.slice() : [value, value, value]);
        showValue(key);
      }
      invalidateTables();
      status(crossCheck() || "");
      invalidate();
    }
    async function renderFloat(o) {
      const width = o.width | 0, height = o.height | 0;
      const target = makeTarget(width, height);
      try {
        drawAtmosphere(target, { position: o.position, look_at: o.look_at, up: o.up ?? [0, 0, 1], fov_deg: o.fov_deg ?? 45,
          projection: o.projection ?? "pinhole" },
          o.sun_direction, o.view_steps ?? 16, o.sun_steps ?? 8,
          Math.max(0, quadratures.indexOf(o.quadrature ?? quadratures[0])),
          Math.max(0, scatterings.indexOf(o.scattering ?? scatterings[0])), o.mode ?? "direct", true,
          o.split_draws ?? state.splitDraws);
        const raw = new Float32Array(width * height * 4);
        gl.readBuffer(gl.COLOR_ATTACHMENT0);
        gl.readPixels(0, 0, width, height, gl.RGBA, gl.FLOAT, raw);
        const out = new Float32Array(raw.length);
        const row = width * 4;
        for (let y = 0; y < height; y++) out.set(raw.subarray((height - 1 - y) * row, (height - y) * row), y * row);
        return out;
      } finally {
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
        target.free();
        invalidate();
      }
    }
    // Frames per second of the full two-pass frame at the canvas size, synchronised each frame.
    function benchmark(frames = 10) {
      const pixel = new Uint8Array(4);
      drawFrame();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
      const t0 = performance.now();
      for (let i = 0; i < frames; i++) {
        drawFrame();
        gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
      }
      const fps = frames * 1000 / (performance.now() - t0);
      // Real time: the sky-view pass alone and the image pass alone (the lookup into the
      // current table), each synchronised: the frame's shares, less the display pass.
      let skyViewMs = null, imageMs = null;
      if (MODES[state.render] === "tables") {
        const sync = new Float32Array(4);
        const t1 = performance.now();
        for (let i = 0; i < frames; i++) {
          drawSkyView(cameraBasis(viewCamera()).position, sunDirection(), state.scattering);
          gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.FLOAT, sync);
        }
        const t2 = performance.now();
        for (let i = 0; i < frames; i++) {
          drawAtmosphere(screen, viewCamera(), sunDirection(), state.viewSteps, state.sunSteps, state.quadrature,
            state.scattering, "tables", false);
          gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.FLOAT, sync);
        }
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
        skyViewMs = (t2 - t1) / frames;
        imageMs = (performance.now() - t2) / frames;
      }
      return { fps, sky_view_ms: skyViewMs, image_ms: imageMs, width: canvas.width, height: canvas.height,
        view_steps: state.viewSteps, sun_steps: state.sunSteps, quadrature: quadratures[state.quadrature],
        scattering: scatterings[state.scattering], mode: MODES[state.render], table_ms: renderer.tableMs(),
        sky_view: skyViewSize, float_format: FLOAT_NAME,
        split_draws: MODES[state.render] === "tables" && state.splitDraws && SPLIT_DRAWS };
    }
    function save() {
      const blob = new Blob([JSON.stringify(getParams(), null, 2) + "\n"], { type: "application/json" });
      const url = URL.createObjectURL(blob);
      const a = document.createElement("a");
      a.href = url;
      a.download = "atmosphere.json";
      document.body.append(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 10000);
    }
    $("save").addEventListener("click", save);

    Object.assign(window.atmos, { getParams, setParams, renderFloat, benchmark, save, schema, gl,
      draw: drawFrame, frameCount: () => frameCount, setView(v) { Object.assign(state, v); showRenderMode(); invalidate(); },
      tableBuilds: renderer.tableBuilds, tableMs: renderer.tableMs, skyViewDraws: renderer.skyViewDraws,
      splitDraws: SPLIT_DRAWS,
      // The scissor box of the split draws for a camera ({position, look_at, up, fov_deg, width, height,
      // projection}): atmos._gl.atmosphere_scissor's, or null.
      atmosphereScissor: (cam, atmosphereRadius = params.atmosphere_radius) =>
        atmosphereScissor(cameraBasis(cam), cam.width, cam.height, atmosphereRadius),
      modes: MODES, setMode(name) {
        if (!MODES.includes(name)) throw new Error(`render mode must be one of ${MODES.join(", ")}, got ${name}`);
        state.render = MODES.indexOf(name); showRenderMode(); invalidate();
      } });
    requestAnimationFrame(loop);
  }

  window.atmos = {};
  window.atmos.ready = main().then(() => true, (e) => {
    status(`viewer failed: ${e.message || e}`);
    console.error(e);
    throw e;
  });
})();
