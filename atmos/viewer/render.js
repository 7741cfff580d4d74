// atmos viewer, the renderer (the second of the page's three scripts; window.atmosRenderer):
// createRenderer(gl, ...) runs the generated WebGL2 shaders on a full-screen triangle.
// Pass 1 renders linear radiance and transmittance into RGBA32F textures (EXT_color_buffer_float);
// pass 2 (the display) adds a star field and the sun disc times the transmittance, applies exposure
// and sRGB.
// With scattering "multiple", four table passes (/transmittance.frag, /mie_moments.frag,
// /multiple.frag, /irradiance.frag) render the tables (Hillaire's, with directional moments)
// into small RGBA32F textures first; they are re-run only when an atmosphere parameter
// changes (invalidateTables), not when the view or the sun moves.
// Render modes (the page's "render" select): "tables" (real time) draws each frame in two
// atmosphere passes, the sky-view pass (/sky_view.frag: a small table of the light around the
// camera, SKY_VIEW_WIDTH x SKY_VIEW_HEIGHT texels into three float textures) and the image shader
// (/realtime.frag) that looks every pixel up there; its table passes (the transmittance table, and
// with "multiple" the other three) run only when an atmosphere parameter changes; it is the default.
// "direct" (the reference) marches every pixel's ray with /shader.frag. Float render targets are
// RGBA32F (EXT_color_buffer_float), else RGBA16F (EXT_color_buffer_half_float).
// With the "split draws" box (on by default on a CPU rasteriser, webgl.js's cpuRasteriser) real time
// draws the image as atmos._gl.render_glsl's split draws, offered where the sky-view textures can be
// filtered LINEAR (RGBA16F always, RGBA32F with OES_texture_float_linear): a cells pass
// (/sky_view_cells.frag) flags the table cells whose pixels are integrated directly, the lookup
// (SKY_VIEW_PASS 1) writes that flag as the pixel's depth and into its transmittance's alpha, the tiles
// pass (/direct_tiles.frag) finds the 16x16-pixel tiles that hold a flagged pixel, and over those tiles
// only (/direct_tiles.vert) the direct integral (SKY_VIEW_PASS 2) is drawn under the depth test, so that
// only the flagged pixels run it (atmos._glsl._direct_tiles, render_glsl's direct_tiles: SwiftShader
// shades every pixel a draw covers); from space the lookup is scissored to the box around the atmosphere and
// a fill draw writes the rest. Otherwise it is one draw (SKY_VIEW_PASS 0), with the branch to the
// direct integral inside: a GPU's choice.
// The reusable pieces (camera basis, scissor box, compile and link, float targets) are webgl.js's.
"use strict";

(function () {
  const { unit, cameraBasis, atmosphereScissor, link, withDefines, definedIn, floatFormat, floatTexture,
    makeTargets, setCamera } = window.atmosWebGL;

  // Pass 2, the display: the star field and the sun disc behind the atmosphere's transmittance, on the
  // view directions of the generated shader's camera_ray(); exposure, then sRGB.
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

  // The renderer of one page's context: `params` is the page's parameter object (read at each draw,
  // so the page edits it in place), `data` params.json, `sources` the generated shaders
  // ({shader, realtime, skyView, skyViewCells, tables: one per tablePasses name}), `scatterings` the
  // ATMOS_SCATTERING order.
  function createRenderer(gl, { schema, params, data, sources, tablePasses: TABLES, scatterings }) {
    const float = floatFormat(gl);
    const FLOAT_NAME = float.name;
    // The split draws' lookup filters the sky-view textures LINEAR: RGBA16F is filterable in WebGL2,
    // RGBA32F only with OES_texture_float_linear; without, real time stays one draw.
    const SPLIT_DRAWS = float.linear;
    // The terms the current parameters do not need, compiled out (atmos._gl._programs.shader_physics:
    // the same image to the bit; the ozone line integrals are ~40 % of SwiftShader's gauss march): a
    // parameter that makes a term needed links the programs with it.
    const physicsDefines = () => [`ATMOS_OZONE ${params.K_O.some((v) => v !== 0) ? 1 : 0}`,
      `ATMOS_SPECTRAL_AEROSOL ${params.angstrom_exponent !== 0 ? 1 : 0}`, `ATMOS_TWO_LOBES ${params.g2_weight !== 0 ? 1 : 0}`];
    // One program per render mode, quadrature, scattering, (real time) SKY_VIEW_PASS and physics, linked on
    // first use: 0 the one draw, 1 the split draws' lookup, 2 their direct integral.
    const atmospherePrograms = new Map();
    function atmosphereProgramFor(quadrature, scattering, mode, skyViewPass = 0) {
      const physics = physicsDefines();
      const key = `${mode}/${quadrature}/${scattering}/${skyViewPass}/${physics}`;
      if (!atmospherePrograms.has(key)) {
        const defines = [`ATMOS_QUADRATURE ${quadrature}`, `ATMOS_SCATTERING ${scattering}`, ...physics];
        if (mode === "tables") defines.push(`SKY_VIEW_PASS ${skyViewPass}`);
        const source = withDefines(mode === "tables" ? sources.realtime : sources.shader, defines);
        const label = mode === "tables" ? `real-time image (pass ${skyViewPass})` : "atmosphere";
        // The split draws' second draw: the flagged tiles' squares (/direct_tiles.vert), not one triangle.
        const vertex = mode === "tables" && skyViewPass === 2 ? sources.directTilesVertex : undefined;
        atmospherePrograms.set(key, link(gl, source, label, vertex));
      }
      return atmospherePrograms.get(key);
    }
    let skyViewCellsProgram = null;  // the split draws' cells pass, linked on first use
    let missFillProgram = null;
    // The sky-view pass, one program per scattering and physics.
    const skyViewPrograms = new Map();
    function skyViewProgramFor(scattering) {
      const physics = physicsDefines();
      const key = `${scattering}/${physics}`;
      if (!skyViewPrograms.has(key)) {
        skyViewPrograms.set(key, link(gl, withDefines(sources.skyView, [`ATMOS_SCATTERING ${scattering}`, ...physics]), "sky-view"));
      }
      return skyViewPrograms.get(key);
    }
    const displayProgram = link(gl, DISPLAY, "display");
    const vao = gl.createVertexArray();

    // The split draws' tiles (atmos._glsl._direct_tiles): DIRECT_TILE x DIRECT_TILE pixels, one texel of the
    // tiles pass's target each.
    const DIRECT_TILE = definedIn(sources.directTiles, "DIRECT_TILE", "direct_tiles.frag");
    let directTilesProgram = null;  // the tiles pass, linked on first use
    // The image target: radiance and transmittance, and with the split draws a depth buffer (the
    // flags of the pixels to integrate directly) and the tiles pass's target (target.tiles).
    function makeTarget(width, height) {
      const target = makeTargets(gl, float, width, height, 2, "image");
      if (!SPLIT_DRAWS) return target;
      target.tiles = makeTargets(gl, float, Math.ceil(width / DIRECT_TILE), Math.ceil(height / DIRECT_TILE), 1,
        "direct tiles");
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
      target.free = () => { free(); target.tiles.free(); gl.deleteRenderbuffer(depth); };
      return target;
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
    const defined = (name) => definedIn(sources.shader, name);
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
          const texture = floatTexture(gl, float, w, h);
          const fb = gl.createFramebuffer();
          gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
          gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, texture, 0);
          if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) {
            throw new Error(`${FLOAT_NAME} ${name} table framebuffer is incomplete`);
          }
          tables[name] = { texture, fb, w, h, program: null, source: sources.tables[k] };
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
    const skyViewSize = ["SKY_VIEW_WIDTH", "SKY_VIEW_HEIGHT"].map((name) => definedIn(sources.skyView, name, "sky_view.frag"));
    const SKY_VIEW_TEXTURES = data.sky_view_textures ?? ["u_sky_view_rayleigh", "u_sky_view_mie", "u_sky_view_rest"];
    const SKY_VIEW_UNIT = 2 + TABLES.length;
    // atmos._glsl.REALTIME_TABLES: the table passes the sky-view pass reads, by scattering.
    const realtimeTables = data.realtime_tables ?? { single: ["transmittance"], multiple: TABLES };
    let skyView = null;  // the pass's framebuffer, made on first use
    let skyViewCells = null;  // the cells pass's (split draws), likewise
    const CELLS_UNIT = SKY_VIEW_UNIT + SKY_VIEW_TEXTURES.length;
    // The tiles pass reads the lookup's transmittance on its own unit (no sampler of the image's draws
    // uses it, so that the attachment is never also their input), the second draw the tiles on the next.
    const IMAGE_TRANSMITTANCE_UNIT = CELLS_UNIT + 1;
    const TILES_UNIT = CELLS_UNIT + 2;
    let skyViewDraws = 0;

    // The sky-view pass for this camera position and sun, then the image shader's uniforms.
    function drawSkyView(position, sun, scattering) {
      const passes = realtimeTables[scatterings[scattering]];
      ensureTables(passes.length);
      if (!skyView) {
        skyView = makeTargets(gl, float, skyViewSize[0], skyViewSize[1], SKY_VIEW_TEXTURES.length, "sky-view");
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
      if (!skyViewCells) skyViewCells = makeTargets(gl, float, skyViewSize[0], skyViewSize[1], 1, "sky-view cells");
      if (!skyViewCellsProgram) skyViewCellsProgram = link(gl, sources.skyViewCells, "sky-view cells");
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

    // Pass 1 (and in the real-time mode the sky-view pass before it): the atmosphere into a
    // target's two float attachments, radiance and transmittance; returns the camera's basis.
    // splitDraws: real time as the split draws (where SPLIT_DRAWS allows) or the one draw.
    function drawAtmosphere(target, cam, sun, viewSteps, sunSteps, quadrature, scattering, mode, skyViewPass,
                            splitDraws) {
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
        setCamera(gl, program, basis, target.width, target.height, sun);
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
      // As atmos._gl.render_glsl(direct_tiles=True): no clear, the fill and the lookup write every pixel's
      // colour and depth (the flag), the flag also into the transmittance's alpha.
      gl.enable(gl.DEPTH_TEST);
      gl.depthMask(true);
      gl.depthFunc(gl.ALWAYS);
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
      gl.disable(gl.SCISSOR_TEST);
      gl.disable(gl.DEPTH_TEST);
      // The tiles pass: which DIRECT_TILE-pixel tiles hold a flagged pixel (atmos._glsl._direct_tiles).
      const tiles = target.tiles;
      if (!directTilesProgram) directTilesProgram = link(gl, sources.directTiles, "direct tiles");
      gl.activeTexture(gl.TEXTURE0 + IMAGE_TRANSMITTANCE_UNIT);
      gl.bindTexture(gl.TEXTURE_2D, target.textures[1]);
      gl.activeTexture(gl.TEXTURE0 + TILES_UNIT);
      gl.bindTexture(gl.TEXTURE_2D, tiles.textures[0]);
      for (const program of [directTilesProgram, programs[1]]) {
        gl.useProgram(program);
        gl.uniform1i(program.loc("u_image_transmittance"), IMAGE_TRANSMITTANCE_UNIT);
        gl.uniform1i(program.loc("u_direct_tiles"), TILES_UNIT);
        gl.uniform2f(program.loc("u_resolution"), target.width, target.height);
      }
      gl.useProgram(directTilesProgram);
      gl.bindFramebuffer(gl.FRAMEBUFFER, tiles.fb);
      gl.viewport(0, 0, tiles.width, tiles.height);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      // The flagged tiles' squares at depth 0.5 < 1: only their flagged pixels, tested before the shader runs
      // (it writes no depth and does not discard); no other pixel is rasterised at all, which SwiftShader
      // needs: it shades every pixel a draw covers, whatever the depth test says.
      gl.bindFramebuffer(gl.FRAMEBUFFER, target.fb);
      gl.viewport(0, 0, target.width, target.height);
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LESS);
      gl.depthMask(false);
      gl.useProgram(programs[1]);
      gl.drawArraysInstanced(gl.TRIANGLES, 0, 6, tiles.width * tiles.height);
      gl.depthMask(true);
      gl.disable(gl.DEPTH_TEST);
      return basis;
    }

    // Pass 2: a target drawn by drawAtmosphere (with its camera's basis and sun) onto the canvas.
    function display(target, basis, width, height, sun, exposure) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.viewport(0, 0, width, height);
      gl.useProgram(displayProgram);
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, target.textures[0]);
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, target.textures[1]);
      gl.uniform1i(displayProgram.loc("u_radiance"), 0);
      gl.uniform1i(displayProgram.loc("u_transmittance"), 1);
      setCamera(gl, displayProgram, basis, width, height, sun);
      gl.uniform3f(displayProgram.loc("u_sun_intensity"), ...params.sun_intensity);
      gl.uniform1f(displayProgram.loc("u_exposure"), exposure);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }

    return { FLOAT_NAME, SPLIT_DRAWS, skyViewSize, makeTarget, drawAtmosphere, drawSkyView, display,
      invalidateTables, tableBuilds: () => tableBuilds, tableMs: () => lastTableMs, skyViewDraws: () => skyViewDraws };
  }

  window.atmosRenderer = Object.freeze({ createRenderer });
})();
