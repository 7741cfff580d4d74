/**
 * atmos/glsl/realtime.glsl: the table-driven ("tables") path, a sky-view table after Hillaire
 * (2020, "A Scalable and Production Ready Sky and Atmosphere Rendering Technique", EGSR, sec. 5.3).
 *
 * The direct path (atmosphere.glsl, integrate_ray) marches every pixel's view ray and, at every
 * sample, a sun ray: view_steps x sun_steps density evaluations a pixel. Seen from one camera
 * position, though, the light arriving along a direction is a smooth function of that direction
 * almost everywhere. This file tabulates it once per frame on a small grid of directions around
 * the camera (the sky-view table, SKY_VIEW_WIDTH x SKY_VIEW_HEIGHT texels, its size independent of
 * the image's) and then looks each pixel up there: a handful of texel fetches a pixel.
 *
 * atmos/_glsl.py appends this file after atmosphere.glsl when a shader is generated with
 * mode="tables" (#define ATMOS_REALTIME 1): generate_sky_view_shader's pass calls sky_view_texel,
 * the image shader calls sky_view_radiance. Both compute the same frame from the same uniforms
 * (u_camera_position, u_sun_direction and the atmosphere's), so they agree on every texel's
 * direction.
 *
 * What the table holds. Along a view ray single scattering is
 *
 *   L_1 = I_s [K_R(lambda) F(nu, 0) S_R + K_M(lambda) F_M(nu) S_M],   S_c = int rho_c T(o, x) T_sun(x) dt,
 *
 * with nu = d.s the same at every sample (K_M(lambda) and the Mie phase F_M, one lobe or two, as
 * in atmosphere.glsl's finish_ray). So the table keeps S_R and S_M (RGB, per unit sun
 * radiance) without the phase functions, and the image shader multiplies by the phases at the
 * pixel's own nu: Mie's forward peak (g = 0.76 puts half its value within ~10 degrees of the sun)
 * is then exact at any table size, as in Bruneton's (2008) separate Rayleigh and Mie tables, and
 * the S_c vary slowly with the azimuth except across the planet's shadow. A third texture holds
 * what has no phase factor: the orders >= 2 (I_s int T J dt, J from the multiple-scattering tables,
 * with ATMOS_SCATTERING 1) and the ground (its own radiance, the sun and sky light it reflects,
 * attenuated to the camera). The alpha channels of the three textures hold the background's
 * transmittance T(o, exit) (red, green, blue): 0 on rays that end on the planet.
 *
 * Texture                 rgb                                   a
 *   u_sky_view_rayleigh   S_R [km]                              T red
 *   u_sky_view_mie        S_M [km]                              T green
 *   u_sky_view_rest       orders >= 2 + ground [I_s units]      T blue
 *
 * The directions. The frame is the camera's zenith up = o / |o|, the sun's azimuth (the unit
 * horizontal part of s) and up x that. The light is mirror-symmetric about the plane of the zenith
 * and the sun (the atmosphere is spherically symmetric), so the azimuth phi from the sun's runs over
 * a half turn only: column i of SKY_VIEW_WIDTH is phi = pi i / (SKY_VIEW_WIDTH - 1).
 *
 * The zenith angle theta is split at the boundary theta_b between rays that end on the planet and
 * rays that leave the atmosphere: the horizon inside the atmosphere, the planet's limb from space;
 * both are cos(theta_b) = -sqrt(|o|^2 - R_p^2) / |o|. The upper half of the rows (SKY_VIEW_HALF
 * rows) covers [theta_top, theta_b] and the lower half [theta_b, pi], each with a row exactly on
 * theta_b, so that the ground/sky discontinuity lies *between* the two halves and no lookup
 * interpolates across it (the image shader decides which half a pixel reads by the same ray-sphere
 * test as integrate_ray, and clamps to that half). Inside the atmosphere theta_top = 0 (the
 * zenith); from space only the cone of directions that meet the atmosphere is tabulated,
 * theta_top = pi - asin(R_a / |o|) (a thin ring of 0.17 degrees for the Earth seen from
 * 21 896 km), and the rest misses it: no light, transmittance 1, no lookup. Within each half the
 * rows follow s = sqrt(angle from theta_b / the half's span), uniform in s (Hillaire's non-linear
 * mapping): the rows crowd quadratically at the horizon and the limb, where the light changes
 * fastest (path lengths through the air grow like 1 / sqrt(angle) there).
 *
 * Each texel's ray is integrated by the direct path's gauss scheme (sky_view_texel), so that the
 * table's only error is its interpolation; where the interpolation cannot follow the light (the
 * edge of the planet's shadow) the image shader integrates the pixel's ray itself
 * (sky_view_radiance).
 */

#ifndef SKY_VIEW_WIDTH
#define SKY_VIEW_WIDTH 128
#define SKY_VIEW_HEIGHT 128
#define SKY_VIEW_STEPS 12
#define SKY_VIEW_SUN_STEPS 6
#define SKY_VIEW_MULTIPLE_STEPS 16
#endif
// Rows per half (the upper: sky, or the atmosphere's ring from space; the lower: the planet).
#define SKY_VIEW_HALF (SKY_VIEW_HEIGHT / 2)
// How far the boundary rows are nudged into their half, in units of its span (sky_view_texel).
const float SKY_VIEW_NUDGE = 1e-4;

struct SkyViewFrame {
  vec3 up;               // unit zenith at the camera, o / |o|
  vec3 toward_sun;       // unit horizontal direction of the sun's azimuth
  vec3 side;             // up x toward_sun: azimuth pi / 2
  float theta_top;       // zenith angle of row 0: 0 inside the atmosphere, its edge from space
  float theta_boundary;  // the horizon (inside) or the planet's limb (from space)
  float c_planet;        // |o|^2 - R_p^2 and |o|^2 - R_a^2 (norm2_minus_square), the ray-sphere tests' c:
  float c_top;           //   worked out once for the frame and for the lookup's two tests
};

/*
 * The frame of a camera at o with the sun towards s. With the sun at the zenith or the nadir
 * every azimuth is alike and any horizontal axis will do.
 */
SkyViewFrame sky_view_frame(Medium m, vec3 camera, vec3 sun) {
  SkyViewFrame f;
  float r = sqrt(dot(camera, camera));
  f.up = camera / r;
  vec3 horizontal = sun - dot(sun, f.up) * f.up;
  if (dot(horizontal, horizontal) < 1e-12) {
    vec3 axis = abs(f.up.x) < 0.9 ? vec3(1.0, 0.0, 0.0) : vec3(0.0, 1.0, 0.0);
    horizontal = axis - dot(axis, f.up) * f.up;
  }
  f.toward_sun = normalize(horizontal);
  f.side = cross(f.up, f.toward_sun);
  f.c_planet = norm2_minus_square(camera, m.R_p);  // > 0 outside the planet
  f.c_top = norm2_minus_square(camera, m.R_a);
  f.theta_boundary = acos(clamp(-sqrt(max(f.c_planet, 0.0)) / r, -1.0, 1.0));
  f.theta_top = f.c_top > 0.0 ? acos(clamp(-sqrt(f.c_top) / r, -1.0, 1.0)) : 0.0;
  return f;
}

/*
 * The direction of texel (i, j) and whether its ray is one that ends on the planet (the lower
 * half). Upper row j (0 .. HALF - 1): s = 1 - j / (HALF - 1), theta = theta_b - s^2 (theta_b -
 * theta_top), so row HALF - 1 is theta_b; lower row HALF + k: s = k / (HALF - 1),
 * theta = theta_b + s^2 (pi - theta_b).
 */
vec3 sky_view_direction(SkyViewFrame f, ivec2 texel, out bool ground) {
  float phi = PI * float(texel.x) / float(SKY_VIEW_WIDTH - 1);
  ground = texel.y >= SKY_VIEW_HALF;
  float theta;
  // The squares kept within [SKY_VIEW_NUDGE, 1 - SKY_VIEW_NUDGE] (see sky_view_texel); theta_top = 0
  // (the zenith) needs no nudge, but a ray straight up has no azimuth to interpolate either way.
  if (ground) {
    float s = float(texel.y - SKY_VIEW_HALF) / float(SKY_VIEW_HALF - 1);
    theta = f.theta_boundary + max(s * s, SKY_VIEW_NUDGE) * (PI - f.theta_boundary);
  } else {
    float s = 1.0 - float(texel.y) / float(SKY_VIEW_HALF - 1);
    theta = f.theta_boundary - clamp(s * s, SKY_VIEW_NUDGE, 1.0 - SKY_VIEW_NUDGE) * (f.theta_boundary - f.theta_top);
  }
  float sin_theta = sin(theta);
  // normalize: the frame is orthonormal, but sin and cos need not be to the last bit (SwiftShader's
  // are off by up to ~1e-4), and from 21 896 km a direction 1e-4 too long or short moves the
  // ray's closest approach by kilometres: the texel would integrate another ray than the lookup's.
  return normalize(cos(theta) * f.up + sin_theta * (cos(phi) * f.toward_sun + sin(phi) * f.side));
}

/*
 * The integrals of one texel's ray
 * --------------------------------
 *
 * Each texel's ray is integrated exactly as the direct path integrates a pixel's with
 * quadrature = "gauss" (view_gauss: SKY_VIEW_STEPS Gauss-Legendre nodes on the lit pieces of the
 * segment, the planet's shadow found in closed form, SKY_VIEW_SUN_STEPS nodes on each sun ray;
 * ground_sun for a lit ground), and, with ATMOS_SCATTERING 1, by multiple_scattering_view with
 * SKY_VIEW_MULTIPLE_STEPS cells. So a texel holds the reference's own integrals for its direction,
 * and the only error of the tables mode is the interpolation between texels. The nodes are fewer
 * than the reference's 16 x 8 (atmos._glsl.SKY_VIEW_STEPS, SKY_VIEW_SUN_STEPS = 12 x 6): on the
 * parity scenes (tests/test_glsl_realtime.py) the p99 against JAX's gauss 16 x 8 stays what it
 * was at 16 x 8 to the third digit (space 1.98e-3, ground 3.59e-3), while the pass costs ~35 %
 * less (for the directly integrated pixels, 10 x 5 and 8 x 8 raised it to 2.6-5.8e-3, 8 x 4 to
 * 1.2 %). The orders >= 2 keep 16 cells
 * (SKY_VIEW_MULTIPLE_STEPS): at 12 the ground's p99 rises from 7.2e-4 to 5.4e-3. A sun transmittance
 * table would be cheaper per sample, but its bilinear optical depths are off by a few 1e-3 near
 * the horizon, which exp(-tau) turns into percent errors where the sunlight grazes the planet
 * (the terminator seen from space): per frame the pass costs SKY_VIEW_WIDTH x SKY_VIEW_HEIGHT x
 * SKY_VIEW_STEPS x (SKY_VIEW_SUN_STEPS + 4) density evaluations, a few percent of the direct
 * path's at 1280 x 720.
 *
 * The boundary rows. The half decides whether a texel's ray ends on the planet; the row on
 * theta_b itself (the ray that grazes the planet) stands for the limit from its side, so it is
 * nudged by SKY_VIEW_NUDGE of its half's span into that side, where ray_setup's ray-sphere test
 * classifies it as the half does. Likewise row 0 from space (the ray that grazes the top of the
 * atmosphere) is nudged inwards.
 */
/*
 * The light values are stored as logarithms. Across the planet's shadow (the terminator seen from
 * space, the Earth's shadow at twilight) and towards the horizon they fall off nearly
 * exponentially over less than a texel, where interpolating the values themselves is off by
 * factors (linear interpolation of e^-x between x = 0 and 5 gives 0.5 for 0.08); interpolating
 * their logarithms follows an exponential exactly and a power law closely. Values below
 * SKY_VIEW_FLOOR (fully shadowed, or a black ground) are stored as its logarithm and read back
 * as (nearly) 0.
 */
#ifndef SKY_VIEW_LOG
#define SKY_VIEW_LOG 1
#endif
const float SKY_VIEW_FLOOR = 1e-30;

vec3 sky_view_encode(vec3 value) {
#if SKY_VIEW_LOG
  return log(max(value, vec3(SKY_VIEW_FLOOR)));
#else
  return value;
#endif
}

vec3 sky_view_decode(vec3 stored) {
#if SKY_VIEW_LOG
  return exp(stored);
#else
  return stored;
#endif
}

/*
 * One texel of the sky-view table: the three RGBA values of the table above (the pass writes
 * them to three colour attachments).
 */
void sky_view_texel(AtmosphereParameters atmosphere, vec3 camera, vec3 sun,
#if ATMOS_SCATTERING == 1
                    sampler2D multiple_table, sampler2D irradiance_table, sampler2D mie_moments_table,
#endif
                    ivec2 texel, out vec4 rayleigh, out vec4 mie, out vec4 rest) {
  Medium m = medium_from(atmosphere);
  SkyViewFrame f = sky_view_frame(m, camera, sun);
  bool ground;
  vec3 direction = sky_view_direction(f, texel, ground);
  RayGeometry g;
  if (!ray_setup(m.R_p, m.R_a, camera, direction, sun, g)) {
    // Only a texel outside the cone of the atmosphere (none after the nudges): no light.
    rayleigh = vec4(sky_view_encode(vec3(0.0)), 1.0);
    mie = vec4(sky_view_encode(vec3(0.0)), 1.0);
    rest = vec4(sky_view_encode(vec3(0.0)), 1.0);
    return;
  }
  // The single-scattering integrals S_R, S_M and the segment's density lengths (integrate_ray_by's
  // gauss branch without the phases, which the image shader applies per pixel).
  vec3 S_R, S_M, segment_depths;
  set_line_nodes(SKY_VIEW_SUN_STEPS);
  view_gauss(m, g, SKY_VIEW_STEPS, SKY_VIEW_SUN_STEPS, S_R, S_M, segment_depths);
  vec3 transmittance = exp(-optical_depth(m, segment_depths));

  // The ground at the ray's end: its own radiance and the sunlight it reflects (finish_ray's),
  // attenuated on the way to the camera; it hides what lies behind.
  vec3 other = vec3(0.0);
  if (g.hit_planet) {
    vec3 ground_sun_transmittance;
    float cos_sun = ground_sun(m, g, 1, SKY_VIEW_SUN_STEPS, ground_sun_transmittance);
    vec3 reflected = atmosphere.surface_albedo / PI * cos_sun * ground_sun_transmittance;
    other = (atmosphere.surface_color + atmosphere.sun_intensity * reflected) * transmittance;
    transmittance = vec3(0.0);
  }
#if ATMOS_SCATTERING == 1
  // The orders >= 2, and the skylight the ground reflects.
  other += multiple_scattering_view(atmosphere, camera, direction, sun, SKY_VIEW_MULTIPLE_STEPS, multiple_table,
                                    irradiance_table, mie_moments_table);
#endif
  rayleigh = vec4(sky_view_encode(S_R), transmittance.r);
  mie = vec4(sky_view_encode(S_M), transmittance.g);
  rest = vec4(sky_view_encode(other), transmittance.b);
}

/*
 * The lookup
 * ----------
 *
 * Bilinear interpolation in one half of a table texture, at column x in [0, SKY_VIEW_WIDTH - 1]
 * and row y in [0, SKY_VIEW_HALF - 1] of the half that starts at row0: by texelFetch and
 * arithmetic (RGBA32F is not filterable in WebGL2 without OES_texture_float_linear, and the
 * hardware's weights have 8 bits on many GPUs).
 */
vec4 sky_view_bilinear(sampler2D table, float x, float y, int row0, inout float spread) {
  float fx = clamp(x, 0.0, float(SKY_VIEW_WIDTH - 1));
  float fy = clamp(y, 0.0, float(SKY_VIEW_HALF - 1));
  int i = min(int(fx), SKY_VIEW_WIDTH - 2);
  int j = min(int(fy), SKY_VIEW_HALF - 2);
  float ax = fx - float(i), ay = fy - float(j);
  vec4 a = texelFetch(table, ivec2(i, row0 + j), 0), b = texelFetch(table, ivec2(i + 1, row0 + j), 0);
  vec4 c = texelFetch(table, ivec2(i, row0 + j + 1), 0), d = texelFetch(table, ivec2(i + 1, row0 + j + 1), 0);
  vec3 highest = max(max(a.rgb, b.rgb), max(c.rgb, d.rgb)), lowest = min(min(a.rgb, b.rgb), min(c.rgb, d.rgb));
  spread = max(spread, max(highest.r - lowest.r, max(highest.g - lowest.g, highest.b - lowest.b)));
  return mix(mix(a, b, ax), mix(c, d, ax), ay);
}

/*
 * Where the table cannot be interpolated. Across the edge of the planet's shadow the light falls
 * to exactly 0 (the whole view ray in the shadow), and its logarithm to -infinity, within a texel:
 * no interpolation follows that, and from space the terminator is a band of such texels across
 * the planet's disk (dark, but not black: the relative error there is the worst of the image). So
 * a pixel whose four texels' logarithms differ by more than SKY_VIEW_SPREAD (a factor
 * e^SKY_VIEW_SPREAD between the brightest and the darkest) is integrated directly instead, by
 * integrate_ray_by's gauss scheme at the texels' SKY_VIEW_STEPS x SKY_VIEW_SUN_STEPS nodes.
 * That is a thin band of the image (the terminator, the planet's shadow at twilight; none on a
 * daylit sky), so the frame's cost stays the lookup's. With ATMOS_SCATTERING 1 such a pixel adds
 * multiple_scattering_view's orders >= 2 at SKY_VIEW_MULTIPLE_STEPS cells, as its texels do (so the image
 * shader then reads the multiple-scattering tables too).
 */
#ifndef SKY_VIEW_SPREAD
#define SKY_VIEW_SPREAD 0.5
#endif

/*
 * SKY_VIEW_DIRECT 0 leaves those pixels to the lookup. On a GPU the branch costs the pixels that
 * take it; llvmpipe, though, runs a branch's code (masked) for whole SIMD groups, and having it in
 * the shader at all costs every pixel: at 1280 x 720 the image takes 3.5-5x the lookup's time
 * (benchmarks/realtime_speed.py). Without it the views from space are off by up to ~20 % at p99
 * along the terminator (ground views are unaffected).
 */
#ifndef SKY_VIEW_DIRECT
#define SKY_VIEW_DIRECT 1
#endif

/*
 * One draw or two. SKY_VIEW_PASS 0 (the default on a GPU) is the one draw above. On a CPU
 * rasteriser (llvmpipe, SwiftShader) the image is drawn in split draws instead, so that the branch
 * is in neither image shader:
 *   SKY_VIEW_PASS 1   the lookup of every pixel (as SKY_VIEW_DIRECT 0), which writes its flag as
 *                     gl_FragDepth (1 where the pixel is to be integrated directly, 0 elsewhere;
 *                     depth test "always") and into its transmittance's alpha (1 - flag:
 *                     sky_view_transmittance_alpha);
 *   SKY_VIEW_PASS 2   the direct integral alone, drawn at depth 0.5 with the test "less" and no
 *                     depth writes: only the flagged pixels pass. The shader writes no depth and does
 *                     not discard, so the test runs before it, and llvmpipe skips the shading of every
 *                     SIMD group of pixels that all fail (a discard, or an if, would not be skipped).
 * SwiftShader skips none: it shades every pixel a draw covers. So there the second draw covers only
 * the screen tiles that hold a flagged pixel, which a tiles pass finds from the alphas
 * (atmos._glsl._direct_tiles); llvmpipe, whose threads would wait for that pass, draws one
 * triangle. atmos._gl draws 1 then 2 (render_glsl's split_draws, direct_tiles).
 */
#ifndef SKY_VIEW_PASS
#define SKY_VIEW_PASS 0
#endif

/*
 * The cells. The flag of a pixel depends only on the four texels it reads, the cell (i, r) whose
 * lower left texel is (i, r) (sky_view_bilinear's i and row0 + j). So llvmpipe's draws get them
 * from a cells pass run after the sky-view pass: one fragment per cell of a SKY_VIEW_WIDTH x
 * SKY_VIEW_HEIGHT single-channel texture, 1 where the cell's spread exceeds SKY_VIEW_SPREAD
 * (cells that would cross a half, or the last column, are never read). Then SKY_VIEW_PASS 1 reads
 * one flag instead of twelve texels, and interpolates by the hardware's bilinear filter (three
 * texture() calls on RGBA32F with LINEAR filtering, which desktop GL and llvmpipe filter in
 * float): the same texel centres and weights as sky_view_bilinear, up to the weights' rounding.
 * On llvmpipe that is a quarter of the lookup's cost.
 */
float sky_view_cell_flag(sampler2D rayleigh_table, sampler2D mie_table, sampler2D rest_table, ivec2 cell) {
  int row0 = cell.y >= SKY_VIEW_HALF ? SKY_VIEW_HALF : 0;
  float x = float(cell.x), y = float(cell.y - row0);
  float spread = 0.0;
  sky_view_bilinear(rayleigh_table, x, y, row0, spread);
  sky_view_bilinear(mie_table, x, y, row0, spread);
  sky_view_bilinear(rest_table, x, y, row0, spread);
  return spread > SKY_VIEW_SPREAD ? 1.0 : 0.0;
}

#if SKY_VIEW_PASS == 1
// The cells pass's flags (SKY_VIEW_PASS 1 only).
uniform sampler2D u_sky_view_cells;
// This pixel's flag, which the lookup also writes as its transmittance's alpha, 1 - flag (the
// tiles pass reads it: atmos._glsl._direct_tiles); 0 on the paths that return before the lookup.
float sky_view_direct_flag = 0.0;

// sky_view_bilinear's interpolation by the hardware (the textures' filter LINEAR, clamped to the
// edge): texel (i, j)'s centre is at ((i + 1/2) / width, (j + 1/2) / height). At level 0 explicitly:
// the table has no mipmaps, and implicit derivatives are undefined after the misses' early return.
vec4 sky_view_filtered(sampler2D table, float x, float y, int row0) {
  float fx = clamp(x, 0.0, float(SKY_VIEW_WIDTH - 1));
  float fy = clamp(y, 0.0, float(SKY_VIEW_HALF - 1));
  return textureLod(table, vec2((fx + 0.5) / float(SKY_VIEW_WIDTH), (fy + float(row0) + 0.5) / float(SKY_VIEW_HEIGHT)), 0.0);
}
#endif

/*
 * sky_view_direct: the direct integral of a pixel the table cannot interpolate (see SKY_VIEW_SPREAD):
 * integrate_ray_by's gauss scheme at the texels' SKY_VIEW_STEPS x SKY_VIEW_SUN_STEPS nodes, plus (with
 * ATMOS_SCATTERING 1) multiple_scattering_view's orders >= 2 at SKY_VIEW_MULTIPLE_STEPS cells, as the texels hold
 * them. The one draw's branch and the split draws' second draw (SKY_VIEW_PASS 2) both call it.
 */
vec3 sky_view_direct(AtmosphereParameters atmosphere, vec3 camera, vec3 direction, vec3 sun,
#if ATMOS_SCATTERING == 1
                     sampler2D multiple_table, sampler2D irradiance_table, sampler2D mie_moments_table,
#endif
                     out vec3 transmittance) {
  vec3 direct = integrate_ray_by(1, atmosphere, camera, direction, sun, SKY_VIEW_STEPS, SKY_VIEW_SUN_STEPS,
                                 transmittance);
#if ATMOS_SCATTERING == 1
  direct += multiple_scattering_view(atmosphere, camera, direction, sun, SKY_VIEW_MULTIPLE_STEPS, multiple_table,
                                     irradiance_table, mie_moments_table);
#endif
  return direct;
}

/*
 * The alpha of the image's transmittance attachment: 1, as the direct mode writes it, but in the split
 * draws' lookup, where it is 0 for a pixel to be integrated directly (its second draw writes 1 back).
 */
float sky_view_transmittance_alpha() {
#if SKY_VIEW_PASS == 1
  return 1.0 - sky_view_direct_flag;
#else
  return 1.0;
#endif
}

/*
 * sky_view_radiance: radiance and background transmittance along a view ray from the camera, as
 * integrate_ray returns them (with ATMOS_SCATTERING 1: plus multiple_scattering_view's), from the
 * sky-view table. A ray that misses the atmosphere gets no light and transmittance 1; the others
 * read the half their ray-sphere test (ray_setup's: the planet ahead, or the camera on it looking
 * down) puts them in, at the table coordinates of their direction, and the phases at d.s.
 */
vec3 sky_view_radiance(AtmosphereParameters atmosphere, vec3 camera, vec3 direction, vec3 sun,
                       sampler2D rayleigh_table, sampler2D mie_table, sampler2D rest_table,
#if ATMOS_SCATTERING == 1
                       sampler2D multiple_table, sampler2D irradiance_table, sampler2D mie_moments_table,
#endif
                       out vec3 transmittance) {
#if SKY_VIEW_PASS == 2
  // Only the flagged pixels reach this draw: their direct integral, as the one draw's branch below.
#if ATMOS_SCATTERING == 1
  return sky_view_direct(atmosphere, camera, direction, sun, multiple_table, irradiance_table, mie_moments_table,
                         transmittance);
#else
  return sky_view_direct(atmosphere, camera, direction, sun, transmittance);
#endif
#else
  Medium m = medium_from(atmosphere);
  SkyViewFrame f = sky_view_frame(m, camera, sun);
  float b = dot3(camera, direction);
  float t_in, t_out;
  bool hit_atmosphere = ray_sphere(b, f.c_top, t_in, t_out) && t_out > 0.0;
  if (!hit_atmosphere) {
    transmittance = vec3(1.0);
    return vec3(0.0);
  }
  float t_ground, t_ground_far;
  bool hit_planet = ray_sphere(b, f.c_planet, t_ground, t_ground_far);
  bool ground = (hit_planet && t_ground > 0.0) || (f.c_planet <= 0.0 && b < 0.0);

  float along = dot(direction, f.toward_sun), across = dot(direction, f.side);
  float sin_theta = sqrt(along * along + across * across);
  float theta = atan(sin_theta, dot(direction, f.up));
  float phi = sin_theta > 0.0 ? atan(abs(across), along) : 0.0;
  float x = phi * (float(SKY_VIEW_WIDTH - 1) / PI);
  float y;
  int row0;
  if (ground) {
    float s = sqrt(max(theta - f.theta_boundary, 0.0) / max(PI - f.theta_boundary, 1e-30));
    y = s * float(SKY_VIEW_HALF - 1);
    row0 = SKY_VIEW_HALF;
  } else {
    float s = sqrt(max(f.theta_boundary - theta, 0.0) / max(f.theta_boundary - f.theta_top, 1e-30));
    y = (1.0 - s) * float(SKY_VIEW_HALF - 1);
    row0 = 0;
  }
#if SKY_VIEW_PASS == 1
  vec4 R = sky_view_filtered(rayleigh_table, x, y, row0);
  vec4 M = sky_view_filtered(mie_table, x, y, row0);
  vec4 rest = sky_view_filtered(rest_table, x, y, row0);
  // The cell sky_view_bilinear would read; its flag: pass 2 integrates this pixel directly.
  ivec2 cell = ivec2(min(int(clamp(x, 0.0, float(SKY_VIEW_WIDTH - 1))), SKY_VIEW_WIDTH - 2),
                     row0 + min(int(clamp(y, 0.0, float(SKY_VIEW_HALF - 1))), SKY_VIEW_HALF - 2));
  sky_view_direct_flag = texelFetch(u_sky_view_cells, cell, 0).r;
  gl_FragDepth = sky_view_direct_flag;
#else
  float spread = 0.0;
  vec4 R = sky_view_bilinear(rayleigh_table, x, y, row0, spread);
  vec4 M = sky_view_bilinear(mie_table, x, y, row0, spread);
  vec4 rest = sky_view_bilinear(rest_table, x, y, row0, spread);
#endif
#if SKY_VIEW_DIRECT && SKY_VIEW_PASS == 0
  if (spread > SKY_VIEW_SPREAD) {
#if ATMOS_SCATTERING == 1
    return sky_view_direct(atmosphere, camera, direction, sun, multiple_table, irradiance_table, mie_moments_table,
                           transmittance);
#else
    return sky_view_direct(atmosphere, camera, direction, sun, transmittance);
#endif
  }
#endif
  float nu = clamp(dot3(direction, sun), -1.0, 1.0);
  transmittance = ground ? vec3(0.0) : vec3(R.a, M.a, rest.a);
  return atmosphere.sun_intensity * (m.K_R * phase_function(nu, 0.0) * sky_view_decode(R.rgb)
                                     + m.K_M * mie_phase(atmosphere, nu) * sky_view_decode(M.rgb))
         + sky_view_decode(rest.rgb);
#endif
}
