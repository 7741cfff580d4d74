// atmos viewer: runs the generated WebGL2 shader (/shader.frag) on a full-screen triangle.
// Pass 1 renders linear radiance and transmittance into RGBA32F textures (EXT_color_buffer_float);
// pass 2 adds a star field and the sun disc times the transmittance, applies exposure and sRGB.
// With scattering "multiple", four table passes (/transmittance.frag, /mie_moments.frag,
// /multiple.frag, /irradiance.frag) render the tables (Hillaire's, with directional moments)
// into small RGBA32F textures first; they are re-run only when an atmosphere parameter
// changes, not when the view or the sun moves.
// Render modes (the "render" select): "tables" (real time) draws each frame in two
// atmosphere passes, the sky-view pass (/sky_view.frag: a small table of the light around the
// camera, SKY_VIEW_WIDTH x SKY_VIEW_HEIGHT texels into three float textures) and the image shader
// (/realtime.frag) that looks every pixel up there; its table passes (the transmittance table, and
// with "multiple" the other three) run only when an atmosphere parameter changes. "direct" (the
// reference, the default: the faster on SwiftShader, docs/viewer.md) marches every pixel's ray with
// /shader.frag. Float render targets are RGBA32F (EXT_color_buffer_float), else RGBA16F
// (EXT_color_buffer_half_float).
// With the "split draws" box (off by default: no faster on SwiftShader) real time draws the image as
// atmos._gl.render_glsl's split draws, offered where the sky-view textures can be filtered LINEAR
// (RGBA16F always, RGBA32F with OES_texture_float_linear): a cells pass (/sky_view_cells.frag) flags the table cells whose pixels are integrated directly, the lookup
// (SKY_VIEW_PASS 1) writes that flag as the pixel's depth, and the direct integral (SKY_VIEW_PASS 2)
// is drawn under the depth test, so that only the flagged pixels run it; from space the lookup is
// scissored to the box around the atmosphere and a fill draw writes the rest. Otherwise it is one
// draw (SKY_VIEW_PASS 0), with the branch to the direct integral inside.
// Controls are generated from /schema.json: a scalar's number input is named "<key>", an RGB
// row has three number inputs named "<key>[0]", "<key>[1]", "<key>[2]".
"use strict";

(function () {
  const VERTEX = `#version 300 es
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}`;

  const DISPLAY = `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
uniform sampler2D u_radiance;
uniform sampler2D u_transmittance;
uniform vec3 u_camera_forward;
uniform vec3 u_camera_right;
uniform vec3 u_camera_up;
uniform float u_tan_half_fov;
uniform int u_projection;
uniform float u_half_fov;
uniform vec2 u_resolution;
uniform vec3 u_sun_direction;
uniform vec3 u_sun_intensity;
uniform float u_exposure;
out vec4 out_color;

float hash(vec3 p) {
  p = fract(p * vec3(0.1031, 0.1030, 0.0973));
  p += dot(p, p.yxz + 33.33);
  return fract((p.x + p.y) * p.z);
}

vec3 stars(vec3 d) {
  const float CELLS = 240.0;
  vec3 q = d * CELLS;
  vec3 cell = floor(q);
  float h = hash(cell);
  if (h < 0.992) return vec3(0.0);
  vec3 centre = cell + 0.5 + 0.35 * (vec3(hash(cell + 1.7), hash(cell + 5.3), hash(cell + 9.1)) - 0.5);
  float fall = smoothstep(0.45, 0.0, length(q - centre));
  float b = (h - 0.992) / 0.008;
  vec3 tint = mix(vec3(1.0, 0.85, 0.7), vec3(0.75, 0.85, 1.0), hash(cell + 3.1));
  return tint * fall * (0.05 + 0.6 * b * b);
}

vec3 srgb_encode(vec3 linear) {
  vec3 x = clamp(linear, 0.0, 1.0);
  return mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), x));
}

// The view direction as the generated shader's camera_ray() (docs/cameras.md); false where
// the pixel is not a ray (outside a fisheye's image circle).
bool view_direction(out vec3 d) {
  if (u_projection == 1) {
    float dx = gl_FragCoord.x * 2.0 - u_resolution.x;
    float dy = gl_FragCoord.y * 2.0 - u_resolution.y;
    float side = min(u_resolution.x, u_resolution.y);
    float r = sqrt(dx * dx + dy * dy);
    if (r > side) return false;
    float theta = r / side * u_half_fov;
    vec2 along = r > 0.0 ? vec2(dx, dy) / r : vec2(0.0);
    d = normalize(cos(theta) * u_camera_forward + sin(theta) * (along.x * u_camera_right + along.y * u_camera_up));
  } else if (u_projection == 2) {
    float phi = (gl_FragCoord.x / u_resolution.x - 0.5) * 6.28318531;
    float theta = (u_resolution.y - gl_FragCoord.y) / u_resolution.y * 3.14159265;
    d = normalize(sin(theta) * (cos(phi) * u_camera_forward + sin(phi) * u_camera_right) + cos(theta) * u_camera_up);
  } else {
    float aspect = u_resolution.x / u_resolution.y;
    float u = (gl_FragCoord.x / u_resolution.x * 2.0 - 1.0) * u_tan_half_fov * aspect;
    float v = (1.0 - (u_resolution.y - gl_FragCoord.y) / u_resolution.y * 2.0) * u_tan_half_fov;
    d = normalize(u_camera_forward + u * u_camera_right + v * u_camera_up);
  }
  return true;
}

void main() {
  ivec2 pixel = ivec2(gl_FragCoord.xy);
  vec3 radiance = texelFetch(u_radiance, pixel, 0).rgb;
  vec3 transmittance = texelFetch(u_transmittance, pixel, 0).rgb;
  vec3 d;
  if (!view_direction(d)) { out_color = vec4(0.0, 0.0, 0.0, 1.0); return; }
  // The sun disc: twice the real angular radius (0.265 deg), with a soft edge.
  float c = dot(d, u_sun_direction);
  float disc = smoothstep(cos(0.0093), cos(0.0080), c);
  vec3 background = stars(d) + disc * u_sun_intensity;
  out_color = vec4(srgb_encode(u_exposure * (radiance + transmittance * background)), 1.0);
}`;

  // atmos._gl._programs._MISS_FILL: what the split draws' lookup leaves outside its scissor box, the rays that
  // miss the atmosphere (no light, transmittance 1), at the triangle's depth 0.5 (not flagged).
  const MISS_FILL = `#version 300 es
precision highp float;
layout(location = 0) out vec4 frag_color;
layout(location = 1) out vec4 frag_transmittance;
void main() {
  frag_color = vec4(0.0, 0.0, 0.0, 1.0);
  frag_transmittance = vec4(1.0);
}`;

  const $ = (id) => document.getElementById(id);
  const status = (text) => { $("status").textContent = text; };
  const DEG = Math.PI / 180;

  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm(a) { return Math.hypot(a[0], a[1], a[2]); }
  function unit(a) { const n = norm(a); return [a[0] / n, a[1] / n, a[2] / n]; }

  // atmos.PROJECTIONS, in the order of the shader's u_projection.
  const PROJECTIONS = ["pinhole", "fisheye", "equirectangular"];

  // As atmos._gl.camera_uniforms / atmos.camera_rays (equirectangular: the horizontal
  // forward, right and the zenith normalize(up)).
  function cameraBasis(cam) {
    const projection = Math.max(0, PROJECTIONS.indexOf(cam.projection ?? "pinhole"));
    let forward = unit(sub(cam.look_at, cam.position));
    const right = unit(cross(forward, cam.up));
    let up = cross(right, forward);
    if (projection === 2) {
      up = unit(cam.up);
      forward = cross(up, right);
    }
    return { position: cam.position, forward, right, up, tanHalf: Math.tan(cam.fov_deg * Math.PI / 360),
      projection, halfFov: cam.fov_deg * Math.PI / 360 };
  }

  function compile(gl, type, source, label) {
    const shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
      throw new Error(`${label} shader: ${gl.getShaderInfoLog(shader)}`);
    }
    return shader;
  }

  function link(gl, fragmentSource, label) {
    const program = gl.createProgram();
    gl.attachShader(program, compile(gl, gl.VERTEX_SHADER, VERTEX, "vertex"));
    gl.attachShader(program, compile(gl, gl.FRAGMENT_SHADER, fragmentSource, label));
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) {
      throw new Error(`${label} program: ${gl.getProgramInfoLog(program)}`);
    }
    const locations = new Map();
    program.loc = (name) => {
      if (!locations.has(name)) locations.set(name, gl.getUniformLocation(program, name));
      return locations.get(name);
    };
    return program;
  }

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
    const [schema, data, shaderSource, realtimeSource, skyViewSource, skyViewCellsSource] = await Promise.all([
      fetchOk("schema.json", "json"), fetchOk("params.json", "json"), fetchOk("shader.frag", "text"),
      fetchOk("realtime.frag", "text"), fetchOk("sky_view.frag", "text"), fetchOk("sky_view_cells.frag", "text"),
    ]);
    // atmos._glsl.TABLE_PASSES, in the order they run (params.json lists them).
    const TABLES = data.table_passes ?? ["transmittance", "mie_moments", "multiple", "irradiance"];
    const tableSources = await Promise.all(TABLES.map((name) => fetchOk(`${name}.frag`, "text")));
    const canvas = $("view");
    const gl = canvas.getContext("webgl2", { antialias: false, depth: false, preserveDrawingBuffer: true });
    if (!gl) throw new Error("WebGL2 is not available");
    // Float render targets: RGBA32F, else RGBA16F (the passes read them with texelFetch only, so
    // neither needs to be filterable); 8 bits cannot hold radiances and optical depths.
    let FLOAT_FORMAT = gl.RGBA32F;
    if (!gl.getExtension("EXT_color_buffer_float")) {
      if (!gl.getExtension("EXT_color_buffer_half_float")) {
        throw new Error("neither EXT_color_buffer_float nor EXT_color_buffer_half_float is available");
      }
      FLOAT_FORMAT = gl.RGBA16F;
    }
    const FLOAT_NAME = FLOAT_FORMAT === gl.RGBA32F ? "RGBA32F" : "RGBA16F";
    // The split draws' lookup filters the sky-view textures LINEAR: RGBA16F is filterable in WebGL2,
    // RGBA32F only with OES_texture_float_linear; without, real time stays one draw.
    const SPLIT_DRAWS = FLOAT_FORMAT === gl.RGBA16F || gl.getExtension("OES_texture_float_linear") !== null;
    function floatTexture(width, height) {
      const t = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.texStorage2D(gl.TEXTURE_2D, 1, FLOAT_FORMAT, width, height);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
      return t;
    }
    // The sources with the compile-time choices (ATMOS_QUADRATURE, ATMOS_SCATTERING) after #version.
    function withDefines(source, defines) {
      const newline = source.indexOf("\n");
      return source.slice(0, newline + 1) + defines.map((d) => `#define ${d}\n`).join("") + source.slice(newline + 1);
    }
    // atmos._glsl.SHADER_MODES: "direct" (/shader.frag) and "tables" (/realtime.frag).
    const MODES = data.shader_modes ?? ["direct", "tables"];
    const MODE_LABELS = { tables: "real time (tables)", direct: "reference (direct)" };
    // One program per render mode, quadrature, scattering and (real time) SKY_VIEW_PASS, linked on
    // first use: 0 the one draw, 1 the split draws' lookup, 2 their direct integral.
    const atmospherePrograms = new Map();
    function atmosphereProgramFor(quadrature, scattering, mode, skyViewPass = 0) {
      const key = `${mode}/${quadrature}/${scattering}/${skyViewPass}`;
      if (!atmospherePrograms.has(key)) {
        const defines = [`ATMOS_QUADRATURE ${quadrature}`, `ATMOS_SCATTERING ${scattering}`];
        if (mode === "tables") defines.push(`SKY_VIEW_PASS ${skyViewPass}`);
        const source = withDefines(mode === "tables" ? realtimeSource : shaderSource, defines);
        atmospherePrograms.set(key, link(gl, source, mode === "tables" ? `real-time image (pass ${skyViewPass})` : "atmosphere"));
      }
      return atmospherePrograms.get(key);
    }
    let skyViewCellsProgram = null;  // the split draws' cells pass, linked on first use
    let missFillProgram = null;
    // The sky-view pass, one program per scattering.
    const skyViewPrograms = new Map();
    function skyViewProgramFor(scattering) {
      if (!skyViewPrograms.has(scattering)) {
        skyViewPrograms.set(scattering, link(gl, withDefines(skyViewSource, [`ATMOS_SCATTERING ${scattering}`]), "sky-view"));
      }
      return skyViewPrograms.get(scattering);
    }
    const displayProgram = link(gl, DISPLAY, "display");
    const vao = gl.createVertexArray();

    // ---- state -------------------------------------------------------------------------
    const byKey = new Map(schema.map((p) => [p.key, p]));
    const quadratures = data.quadratures ?? ["midpoint"];  // ATMOS_QUADRATURE order
    const scatterings = data.scatterings ?? ["single", "multiple"];  // ATMOS_SCATTERING order
    const params = {};
    for (const p of schema) {
      const v = data.atmosphere[p.key] ?? p.default;
      params[p.key] = Array.isArray(v) ? v.slice() : v;
    }
    const radius = (key) => params[key];
    const state = {
      // An index into MODES: the reference (direct), the faster on SwiftShader at the tests' 480×270
      // page (docs/viewer.md, "Render modes"), unless the server offers only the tables mode.
      render: Math.max(0, MODES.indexOf("direct")),
      mode: "space", exposure: 1, viewSteps: data.view_steps ?? 16, sunSteps: data.sun_steps ?? 8,
      quadrature: Math.max(0, quadratures.indexOf(data.quadrature ?? quadratures[0])),
      scattering: Math.max(0, scatterings.indexOf(data.scattering ?? scatterings[0])),
      space: { az: 0, el: 0, dist: 21896 * radius("planet_radius") / 6360, fov: 45 },
      ground: { yaw: Math.PI / 2, pitch: 0.15, alt: 0.5, fov: 70 },
      sunAz: 0, sunEl: 0,
      // An index into PROJECTIONS; a fisheye has its own field of view (180: all-sky).
      projection: 0, fisheyeFov: 180,
      // Real time as the split draws (the "split draws" box, where the sky-view textures are
      // filterable) or the one draw, the default: on SwiftShader the split draws were no faster from
      // space and 3-4x slower on the ground (docs/viewer.md), and on a GPU the one draw is
      // realtime.glsl's choice.
      splitDraws: false,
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
    // The image target: radiance and transmittance, and with the split draws a depth buffer (the
    // flags of the pixels to integrate directly).
    function makeTarget(width, height) {
      const target = makeTargets(width, height, 2, "image");
      if (!SPLIT_DRAWS) return target;
      const depth = gl.createRenderbuffer();
      gl.bindRenderbuffer(gl.RENDERBUFFER, depth);
      gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, width, height);
      gl.bindFramebuffer(gl.FRAMEBUFFER, target.fb);
      gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, depth);
      const complete = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.bindRenderbuffer(gl.RENDERBUFFER, null);
      if (!complete) throw new Error(`${FLOAT_NAME} image framebuffer with a depth buffer is incomplete`);
      const free = target.free;
      target.free = () => { free(); gl.deleteRenderbuffer(depth); };
      return target;
    }
    // A framebuffer of `count` float colour attachments of width x height texels.
    function makeTargets(width, height, count, label) {
      const textures = Array.from({ length: count }, () => floatTexture(width, height));
      const fb = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
      textures.forEach((t, i) => gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0 + i, gl.TEXTURE_2D, t, 0));
      const buffers = textures.map((_, i) => gl.COLOR_ATTACHMENT0 + i);
      gl.drawBuffers(buffers);
      const complete = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      if (!complete) throw new Error(`${FLOAT_NAME} ${label} framebuffer is incomplete`);
      return { width, height, fb, textures, buffers,
        free() { gl.deleteFramebuffer(fb); textures.forEach((t) => gl.deleteTexture(t)); } };
    }

    function setCamera(program, basis, width, height, sun) {
      gl.uniform3f(program.loc("u_camera_position"), ...basis.position);
      gl.uniform3f(program.loc("u_camera_forward"), ...basis.forward);
      gl.uniform3f(program.loc("u_camera_right"), ...basis.right);
      gl.uniform3f(program.loc("u_camera_up"), ...basis.up);
      gl.uniform1f(program.loc("u_tan_half_fov"), basis.tanHalf);
      gl.uniform1i(program.loc("u_projection"), basis.projection);
      gl.uniform1f(program.loc("u_half_fov"), basis.halfFov);
      gl.uniform2f(program.loc("u_resolution"), width, height);
      gl.uniform3f(program.loc("u_sun_direction"), ...unit(Array.from(new Float32Array(sun))));
    }

    function setAtmosphere(program) {
      for (const p of schema) {
        const loc = program.loc(`u_${p.key}`);
        const v = params[p.key];
        if (p.size === 1) gl.uniform1f(loc, v); else gl.uniform3f(loc, v[0], v[1], v[2]);
      }
    }

    // ---- the tables of scattering "multiple" ----------------------------------------------
    // Sizes as generated into the shader (atmos._glsl.table_shape): texel (i, j) is table[i, j].
    function definedIn(source, name, label = "shader.frag") {
      const m = source.match(new RegExp(`^#define ${name} (\\d+)$`, "m"));
      if (!m) throw new Error(`${label} lacks #define ${name}`);
      return Number(m[1]);
    }
    const defined = (name) => definedIn(shaderSource, name);
    const tableShapes = {
      transmittance: [defined("TRANSMITTANCE_WIDTH"), defined("TRANSMITTANCE_HEIGHT")],
      mie_moments: [1, 1],  // rgb = the Mie phase's lambda_0..2
      // One block of MULTIPLE_WIDTH columns per harmonic, side by side.
      multiple: [defined("MULTIPLE_MOMENTS") * defined("MULTIPLE_WIDTH"), defined("MULTIPLE_HEIGHT")],
      irradiance: [defined("IRRADIANCE_SIZE"), 1],
    };
    let tables = null;  // {name: {texture, fb}}, made and linked on first use
    // How many of TABLES (a prefix: each pass reads the earlier ones) hold the current
    // atmosphere; 0 after a parameter change.
    let tablesCurrent = 0;
    let tableBuilds = 0;
    let lastTableMs = 0;
    // Table `name` is read through texture unit 2 + its index in TABLES (0 and 1 are the display's).
    const tableUnit = (name) => 2 + TABLES.indexOf(name);
    function bindTables(program, names) {
      for (const name of names) {
        gl.activeTexture(gl.TEXTURE0 + tableUnit(name));
        gl.bindTexture(gl.TEXTURE_2D, tables[name].texture);
        gl.uniform1i(program.loc(`u_${name}_table`), tableUnit(name));
      }
    }
    // Run the first `count` table passes unless they already hold the current atmosphere.
    function ensureTables(count) {
      if (tablesCurrent >= count) return;
      if (!tables) {
        tables = {};
        TABLES.forEach((name, k) => {
          const [w, h] = tableShapes[name];
          const texture = floatTexture(w, h);
          const fb = gl.createFramebuffer();
          gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
          gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, texture, 0);
          if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) {
            throw new Error(`${FLOAT_NAME} ${name} table framebuffer is incomplete`);
          }
          tables[name] = { texture, fb, w, h, program: null, source: tableSources[k] };
        });
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      }
      const t0 = performance.now();
      TABLES.slice(tablesCurrent, count).forEach((name) => {
        const t = tables[name];
        if (!t.program) t.program = link(gl, t.source, `${name} table`);
        gl.useProgram(t.program);
        setAtmosphere(t.program);
        bindTables(t.program, TABLES.slice(0, TABLES.indexOf(name)));
        gl.bindFramebuffer(gl.FRAMEBUFFER, t.fb);
        gl.drawBuffers([gl.COLOR_ATTACHMENT0]);
        gl.viewport(0, 0, t.w, t.h);
        gl.bindVertexArray(vao);
        gl.drawArrays(gl.TRIANGLES, 0, 3);
      });
      // Wait for the passes (a one-texel read) so that the timing is honest; they run rarely.
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.FLOAT, new Float32Array(4));
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      lastTableMs = performance.now() - t0;
      tablesCurrent = count;
      tableBuilds += 1;
    }
    function invalidateTables() { tablesCurrent = 0; }

    // ---- the sky-view table of the real-time mode ------------------------------------------
    // atmos._glsl.SKY_VIEW_SIZE, as generated into /sky_view.frag; the image shader reads its
    // three textures through SKY_VIEW_TEXTURES on units SKY_VIEW_UNIT, +1, +2.
    const skyViewSize = ["SKY_VIEW_WIDTH", "SKY_VIEW_HEIGHT"].map((name) => definedIn(skyViewSource, name, "sky_view.frag"));
    const SKY_VIEW_TEXTURES = data.sky_view_textures ?? ["u_sky_view_rayleigh", "u_sky_view_mie", "u_sky_view_rest"];
    const SKY_VIEW_UNIT = 2 + TABLES.length;
    // atmos._glsl.REALTIME_TABLES: the table passes the sky-view pass reads, by scattering.
    const realtimeTables = data.realtime_tables ?? { single: ["transmittance"], multiple: TABLES };
    let skyView = null;  // the pass's framebuffer, made on first use
    let skyViewCells = null;  // the cells pass's (split draws), likewise
    const CELLS_UNIT = SKY_VIEW_UNIT + SKY_VIEW_TEXTURES.length;
    let skyViewDraws = 0;

    // The sky-view pass for this camera position and sun, then the image shader's uniforms.
    function drawSkyView(position, sun, scattering) {
      const passes = realtimeTables[scatterings[scattering]];
      ensureTables(passes.length);
      if (!skyView) {
        skyView = makeTargets(skyViewSize[0], skyViewSize[1], SKY_VIEW_TEXTURES.length, "sky-view");
        // The split draws' lookup interpolates by the hardware's filter, clamped to the edge (texelFetch,
        // the one draw's and the cells pass's, ignores both).
        for (const t of skyView.textures) {
          gl.bindTexture(gl.TEXTURE_2D, t);
          const filter = SPLIT_DRAWS ? gl.LINEAR : gl.NEAREST;
          gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, filter);
          gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, filter);
          gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
          gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
        }
      }
      const program = skyViewProgramFor(scattering);
      gl.useProgram(program);
      setAtmosphere(program);
      bindTables(program, passes);
      gl.uniform3f(program.loc("u_camera_position"), ...position);
      gl.uniform3f(program.loc("u_sun_direction"), ...unit(Array.from(new Float32Array(sun))));
      gl.bindFramebuffer(gl.FRAMEBUFFER, skyView.fb);
      gl.viewport(0, 0, skyView.width, skyView.height);
      gl.bindVertexArray(vao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      skyViewDraws += 1;
      if (SPLIT_DRAWS) drawSkyViewCells();
    }

    // The split draws' cells pass: one fragment per cell of the table, 1 where its pixels are
    // integrated directly (realtime.glsl, sky_view_cell_flag).
    function drawSkyViewCells() {
      if (!skyViewCells) skyViewCells = makeTargets(skyViewSize[0], skyViewSize[1], 1, "sky-view cells");
      if (!skyViewCellsProgram) skyViewCellsProgram = link(gl, skyViewCellsSource, "sky-view cells");
      gl.useProgram(skyViewCellsProgram);
      bindSkyView(skyViewCellsProgram);
      gl.bindFramebuffer(gl.FRAMEBUFFER, skyViewCells.fb);
      gl.viewport(0, 0, skyViewCells.width, skyViewCells.height);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
    function bindSkyView(program) {
      SKY_VIEW_TEXTURES.forEach((name, k) => {
        gl.activeTexture(gl.TEXTURE0 + SKY_VIEW_UNIT + k);
        gl.bindTexture(gl.TEXTURE_2D, skyView.textures[k]);
        gl.uniform1i(program.loc(name), SKY_VIEW_UNIT + k);
      });
    }

    // atmos._gl.atmosphere_scissor: the pixels of a pinhole camera outside the atmosphere that can
    // see it, as a scissor box [x, y, width, height] (y from the bottom), or null for the whole image
    // (inside the atmosphere, the atmosphere's cone partly behind the camera, another projection).
    // The directions that meet the sphere of radius R_a form the cone about -o / |o| of half-angle
    // asin(R_a / |o|); the box bounds the projection of 256 directions on its rim, widened by
    // SCISSOR_MARGIN and one pixel on every side (double precision here: the rays outside it miss
    // the atmosphere whatever the shader's rounding).
    const SCISSOR_MARGIN = 2e-3;  // [rad], atmos._gl._geometry._SCISSOR_MARGIN: ~2 pixels of the 45° space view at 720 rows
    function atmosphereScissor(basis, width, height, atmosphereRadius) {
      if (basis.projection !== 0) return null;
      const o = basis.position, distance = norm(o);
      if (distance <= atmosphereRadius) return null;
      const half = Math.asin(atmosphereRadius / distance) + SCISSOR_MARGIN;
      if (half >= Math.PI / 2) return null;
      const axis = [-o[0] / distance, -o[1] / distance, -o[2] / distance];
      const side = unit(cross(axis, Math.abs(axis[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0]));
      const other = cross(axis, side);
      const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
      let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
      for (let k = 0; k < 256; k++) {
        const turn = 2 * Math.PI * k / 256, c = Math.cos(half), sc = Math.sin(half) * Math.cos(turn), ss = Math.sin(half) * Math.sin(turn);
        const rim = [0, 1, 2].map((i) => c * axis[i] + sc * side[i] + ss * other[i]);
        const ahead = dot(rim, basis.forward);
        if (ahead <= 1e-3) return null;
        // The shader's pinhole rays inverted: u = d.right / d.forward over tan(fov/2) aspect, v likewise.
        const column = (dot(rim, basis.right) / ahead / (basis.tanHalf * width / height) + 1) / 2 * width;
        const row = (dot(rim, basis.up) / ahead / basis.tanHalf + 1) / 2 * height;  // from the bottom, as gl_FragCoord.y
        x0 = Math.min(x0, column); x1 = Math.max(x1, column); y0 = Math.min(y0, row); y1 = Math.max(y1, row);
      }
      const left = Math.max(Math.floor(x0) - 1, 0), right = Math.min(Math.ceil(x1) + 1, width);
      const bottom = Math.max(Math.floor(y0) - 1, 0), top = Math.min(Math.ceil(y1) + 1, height);
      return [left, bottom, Math.max(right - left, 0), Math.max(top - bottom, 0)];
    }

    // Pass 1 (and in the real-time mode the sky-view pass before it): the atmosphere into a
    // target's two float attachments, radiance and transmittance.
    // splitDraws: real time as the split draws (where SPLIT_DRAWS allows) or the one draw.
    function drawAtmosphere(target, cam, sun, viewSteps, sunSteps, quadrature = state.quadrature,
                            scattering = state.scattering, mode = MODES[state.render], skyViewPass = true,
                            splitDraws = state.splitDraws) {
      const basis = cameraBasis(cam);
      if (mode === "tables" && skyViewPass) drawSkyView(basis.position, sun, scattering);
      if (scattering === 1) ensureTables(TABLES.length);
      const split = mode === "tables" && splitDraws && SPLIT_DRAWS;
      const passes = mode !== "tables" ? [0] : split ? [1, 2] : [0];
      const programs = passes.map((k) => atmosphereProgramFor(quadrature, scattering, mode, k));
      for (const program of programs) {
        gl.useProgram(program);
        setAtmosphere(program);
        if (mode === "tables") bindSkyView(program);
        if (split) {
          gl.activeTexture(gl.TEXTURE0 + CELLS_UNIT);
          gl.bindTexture(gl.TEXTURE_2D, skyViewCells.textures[0]);
          gl.uniform1i(program.loc("u_sky_view_cells"), CELLS_UNIT);
        }
        // The multiple-scattering tables: the direct march reads them, and so does the real-time image
        // shader where it integrates a pixel itself (the planet's shadow edge). A sampler left unset
        // would read unit 0, the display's radiance texture.
        if (scattering === 1) bindTables(program, ["multiple", "irradiance", "mie_moments"]);
        setCamera(program, basis, target.width, target.height, sun);
        gl.uniform1i(program.loc("u_view_steps"), viewSteps);
        gl.uniform1i(program.loc("u_sun_steps"), sunSteps);
      }
      gl.bindFramebuffer(gl.FRAMEBUFFER, target.fb);
      gl.viewport(0, 0, target.width, target.height);
      gl.bindVertexArray(vao);
      if (!split) {
        gl.useProgram(programs[0]);
        gl.drawArrays(gl.TRIANGLES, 0, 3);
        return basis;
      }
      // As atmos._gl.render_glsl: no clear, the first draws write every pixel's colour and depth.
      gl.enable(gl.DEPTH_TEST);
      gl.depthMask(true);
      gl.depthFunc(gl.ALWAYS);  // the lookup writes every pixel's flag
      const box = atmosphereScissor(basis, target.width, target.height, params.atmosphere_radius);
      if (box) {
        if (!missFillProgram) missFillProgram = link(gl, MISS_FILL, "miss fill");
        gl.useProgram(missFillProgram);
        gl.drawArrays(gl.TRIANGLES, 0, 3);  // depth 0.5: not flagged
        gl.enable(gl.SCISSOR_TEST);
        gl.scissor(...box);
      }
      gl.useProgram(programs[0]);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      // The triangle's depth 0.5 < 1: only the flagged pixels, tested before the shader runs (it
      // writes no depth and does not discard).
      gl.depthFunc(gl.LESS);
      gl.depthMask(false);
      gl.useProgram(programs[1]);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      gl.depthMask(true);
      gl.disable(gl.SCISSOR_TEST);
      gl.disable(gl.DEPTH_TEST);
      return basis;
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
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.viewport(0, 0, width, height);
      gl.useProgram(displayProgram);
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, screen.textures[0]);
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, screen.textures[1]);
      gl.uniform1i(displayProgram.loc("u_radiance"), 0);
      gl.uniform1i(displayProgram.loc("u_transmittance"), 1);
      setCamera(displayProgram, basis, width, height, sun);
      gl.uniform3f(displayProgram.loc("u_sun_intensity"), ...params.sun_intensity);
      gl.uniform1f(displayProgram.loc("u_exposure"), state.exposure);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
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
        scattering: scatterings[state.scattering], mode: MODES[state.render], table_ms: lastTableMs,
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
      tableBuilds: () => tableBuilds, tableMs: () => lastTableMs, skyViewDraws: () => skyViewDraws,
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
