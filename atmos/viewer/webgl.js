// atmos viewer, the reusable pieces (the first of the page's three scripts; window.atmosWebGL):
// 3-vector math; the camera basis as the generated shader's camera_ray() (docs/cameras.md) and the
// split draws' scissor box around the atmosphere (atmos._gl.atmosphere_scissor); the WebGL2 helpers
// (the full-screen triangle's vertex shader, compile and link, #define insertion and lookup in the
// generated sources, float textures and framebuffers, the camera uniforms); and the choice of the
// float render-target format. Nothing here knows the atmosphere's passes (render.js) or the page's
// controls (viewer.js).
"use strict";

(function () {
  // Every pass draws one full-screen triangle (no vertex buffer: gl_VertexID).
  const VERTEX = `#version 300 es
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}`;

  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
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

  function compile(gl, type, source, label) {
    const shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
      throw new Error(`${label} shader: ${gl.getShaderInfoLog(shader)}`);
    }
    return shader;
  }

  // A program of a fragment shader and the full-screen triangle's vertex shader (or vertexSource);
  // program.loc(name) caches the uniform locations.
  function link(gl, fragmentSource, label, vertexSource = VERTEX) {
    const program = gl.createProgram();
    gl.attachShader(program, compile(gl, gl.VERTEX_SHADER, vertexSource, `${label} vertex`));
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

  // The sources with the compile-time choices (ATMOS_QUADRATURE, ATMOS_SCATTERING) after #version.
  function withDefines(source, defines) {
    const newline = source.indexOf("\n");
    return source.slice(0, newline + 1) + defines.map((d) => `#define ${d}\n`).join("") + source.slice(newline + 1);
  }

  // The integer a generated source #defines as `name` (a table's size, say).
  function definedIn(source, name, label = "shader.frag") {
    const m = source.match(new RegExp(`^#define ${name} (\\d+)$`, "m"));
    if (!m) throw new Error(`${label} lacks #define ${name}`);
    return Number(m[1]);
  }

  // Float render targets: RGBA32F, else RGBA16F (the passes read them with texelFetch only, so
  // neither needs to be filterable); 8 bits cannot hold radiances and optical depths.
  // {format, name, linear}: linear is whether its textures can be filtered LINEAR (what the split
  // draws' lookup needs): RGBA16F is filterable in WebGL2, RGBA32F only with OES_texture_float_linear.
  function floatFormat(gl) {
    let format = gl.RGBA32F;
    if (!gl.getExtension("EXT_color_buffer_float")) {
      if (!gl.getExtension("EXT_color_buffer_half_float")) {
        throw new Error("neither EXT_color_buffer_float nor EXT_color_buffer_half_float is available");
      }
      format = gl.RGBA16F;
    }
    const name = format === gl.RGBA32F ? "RGBA32F" : "RGBA16F";
    const linear = format === gl.RGBA16F || gl.getExtension("OES_texture_float_linear") !== null;
    return { format, name, linear };
  }

  // Whether the context is a CPU rasteriser (SwiftShader, Mesa's llvmpipe or softpipe): there a shader's
  // branch costs every pixel of a SIMD group, taken or not, so real time draws the split draws.
  function cpuRasteriser(gl) {
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    return /swiftshader|llvmpipe|softpipe/i.test(renderer);
  }

  // A width x height texture of floatFormat's `float`, NEAREST-filtered.
  function floatTexture(gl, float, width, height) {
    const t = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, t);
    gl.texStorage2D(gl.TEXTURE_2D, 1, float.format, width, height);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    return t;
  }

  // A framebuffer of `count` float colour attachments of width x height texels.
  function makeTargets(gl, float, width, height, count, label) {
    const textures = Array.from({ length: count }, () => floatTexture(gl, float, width, height));
    const fb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    textures.forEach((t, i) => gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0 + i, gl.TEXTURE_2D, t, 0));
    const buffers = textures.map((_, i) => gl.COLOR_ATTACHMENT0 + i);
    gl.drawBuffers(buffers);
    const complete = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    if (!complete) throw new Error(`${float.name} ${label} framebuffer is incomplete`);
    return { width, height, fb, textures, buffers,
      free() { gl.deleteFramebuffer(fb); textures.forEach((t) => gl.deleteTexture(t)); } };
  }

  // The camera uniforms of the generated shaders (and the display pass) for a cameraBasis.
  function setCamera(gl, program, basis, width, height, sun) {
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

  window.atmosWebGL = Object.freeze({
    sub, cross, dot, norm, unit, PROJECTIONS, cameraBasis, SCISSOR_MARGIN, atmosphereScissor,
    link, withDefines, definedIn, floatFormat, cpuRasteriser, floatTexture, makeTargets, setCamera,
  });
})();
