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
 *   L_1 = I_s [K_R(lambda) F(nu, 0) S_R + K_M F(nu, g) S_M],   S_c = int rho_c T(o, x) T_sun(x) dt,
 *
 * with nu = d.s the same at every sample. So the table keeps S_R and S_M (RGB, per unit sun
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
 * The march (sky_view_texel) runs SKY_VIEW_STEPS cells on each texel's ray, uses the
 * transmittance table for the sun's light (no inner sun loop) and, with ATMOS_SCATTERING 1,
 * multiple_source for the orders >= 2 and the irradiance table on the ground; see there.
 */

#ifndef SKY_VIEW_WIDTH
#define SKY_VIEW_WIDTH 128
#define SKY_VIEW_HEIGHT 128
#define SKY_VIEW_STEPS 32
#endif
// Rows per half (the upper: sky, or the atmosphere's ring from space; the lower: the planet).
#define SKY_VIEW_HALF (SKY_VIEW_HEIGHT / 2)

struct SkyViewFrame {
  vec3 up;               // unit zenith at the camera, o / |o|
  vec3 toward_sun;       // unit horizontal direction of the sun's azimuth
  vec3 side;             // up x toward_sun: azimuth pi / 2
  float theta_top;       // zenith angle of row 0: 0 inside the atmosphere, its edge from space
  float theta_boundary;  // the horizon (inside) or the planet's limb (from space)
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
  float q_planet = norm2_minus_square(camera, m.R_p);  // |o|^2 - R_p^2 > 0 outside the planet
  float q_top = norm2_minus_square(camera, m.R_a);
  f.theta_boundary = acos(clamp(-sqrt(max(q_planet, 0.0)) / r, -1.0, 1.0));
  f.theta_top = q_top > 0.0 ? acos(clamp(-sqrt(q_top) / r, -1.0, 1.0)) : 0.0;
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
  if (ground) {
    float s = float(texel.y - SKY_VIEW_HALF) / float(SKY_VIEW_HALF - 1);
    theta = f.theta_boundary + s * s * (PI - f.theta_boundary);
  } else {
    float s = 1.0 - float(texel.y) / float(SKY_VIEW_HALF - 1);
    theta = f.theta_boundary - s * s * (f.theta_boundary - f.theta_top);
  }
  float sin_theta = sin(theta);
  return cos(theta) * f.up + sin_theta * (cos(phi) * f.toward_sun + sin(phi) * f.side);
}

/*
 * The march of one texel's ray
 * ----------------------------
 *
 * The segment runs from where the ray enters the atmosphere (the camera, if inside) to where it
 * leaves it, or to the ground for a lower-half texel (the near root of the planet; the tangent
 * point -b for the boundary row, whose ray grazes it). The half decides, not a ray-sphere test:
 * the boundary rows are the limits from either side.
 *
 * Samples. The heights along a ray grow fastest away from its lowest point t* (the closest
 * approach to the planet's centre, clamped to the segment), where the density peaks, so the
 * SKY_VIEW_STEPS + 1 sample points crowd there: in u = k / SKY_VIEW_STEPS, the points on
 * [0, t*] and [t*, L] are t* -/+ (distance) (u-distance)^2, the u-share of each side its share of L.
 *
 * Cells. Between two samples a and b every integrand here is close to an exponential in t (the
 * density exp(-h / H) with h nearly linear in t, times transmittances), so each cell is integrated
 * as one: int_a^b f dt = dt (f_a - f_b) / x with x = ln(f_a / f_b), which is exact for an
 * exponential and needs no logarithm where x is known: for rho_c, x = (h_b - h_a) / H_c; for
 * rho_c T T_sun, x adds the optical depths' differences. A cell with one end in the planet's shadow
 * (T_sun = 0) is a trapezoid. The ozone density (a tent, linear in h) is a trapezoid too. With 32
 * cells, a ray's sums are within ~1e-3 of the converged integral where a midpoint rule of as many
 * cells is several percent off (a cell is up to 2 km at the Mie scale height of 1.2 km).
 */

// (1 - exp(-x)) / x given decay = exp(-x), and its series near x = 0 (to x^2: 1e-10 relative below 1e-3).
vec3 exponential_mean(vec3 x, vec3 decay) {
  vec3 series = 1.0 - x * (0.5 - x * (1.0 / 6.0));
  vec3 exact = (1.0 - decay) / x;
  return mix(exact, series, lessThan(abs(x), vec3(1e-3)));
}

// The sample point k of SKY_VIEW_STEPS on [0, L], crowded about t_low (see above).
float sky_view_sample(int k, float L, float t_low) {
  float u = float(k) / float(SKY_VIEW_STEPS);
  float u_low = L > 0.0 ? t_low / L : 0.0;
  if (u <= u_low) {
    float a = (u_low - u) / u_low;
    return t_low - t_low * (a * a);
  }
  float a = (u - u_low) / (1.0 - u_low);
  return t_low + (L - t_low) * (a * a);
}

#if ATMOS_SCATTERING == 1
/*
 * The sky's irradiance of the ground at sun zenith cosine cos_sun, per unit I_s (the lookup of
 * multiple_scattering_view: linear in x_mu = sun_coordinate(mu_s)).
 */
vec3 sky_view_ground_irradiance(sampler2D irradiance_table, Medium m, float cos_sun) {
  float x = clamp(sun_coordinate(m, cos_sun), 0.0, 1.0) * float(IRRADIANCE_SIZE - 1);
  int j = clamp(int(floor(x)), 0, IRRADIANCE_SIZE - 2);
  float a = x - float(j);
  return texelFetch(irradiance_table, ivec2(j, 0), 0).rgb * (1.0 - a)
         + texelFetch(irradiance_table, ivec2(j + 1, 0), 0).rgb * a;
}
#endif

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
void sky_view_texel(AtmosphereParameters atmosphere, vec3 camera, vec3 sun, sampler2D transmittance_table,
#if ATMOS_SCATTERING == 1
                    sampler2D multiple_table, sampler2D irradiance_table, sampler2D mie_moments_table,
#endif
                    ivec2 texel, out vec4 rayleigh, out vec4 mie, out vec4 rest) {
  Medium m = medium_from(atmosphere);
  SkyViewFrame f = sky_view_frame(m, camera, sun);
  bool ground;
  vec3 direction = sky_view_direction(f, texel, ground);

  // The segment [t_near, t_end] (see above; ray_setup's geometry with the half's classification).
  float b = dot3(camera, direction);
  float t_in, t_out;
  ray_sphere(b, norm2_minus_square(camera, m.R_a), t_in, t_out);
  float t_near = max(t_in, 0.0);
  float t_end = t_out;
  if (ground) {
    float c_planet = norm2_minus_square(camera, m.R_p);
    float t_ground, t_ground_far;
    bool hits = ray_sphere(b, c_planet, t_ground, t_ground_far);
    t_end = c_planet <= 0.0 ? 0.0 : (hits ? max(t_ground, 0.0) : max(-b, 0.0));
  }
  float L = max(t_end - t_near, 0.0);
  vec3 x0 = camera + t_near * direction;
  float b0 = dot3(x0, direction);
  float q0 = norm2_minus_square(x0, m.R_p);
  float b_sun0 = dot3(x0, sun);
  float mu = dot3(direction, sun);
  float t_low = clamp(-b0, 0.0, L);  // the lowest point of the segment
#if ATMOS_SCATTERING == 1
  vec3 mie_moments = texelFetch(mie_moments_table, ivec2(0, 0), 0).rgb;
#endif

  // Running values at the previous sample a: optical depth from x_0 (RGB), the sun's optical depth,
  // whether it is lit, the densities and height.
  vec3 tau = vec3(0.0);
  vec3 S_R = vec3(0.0), S_M = vec3(0.0), multiple = vec3(0.0);
  float t_a = 0.0;
  float q_a = q0;
  float h_a = sample_height(q_a, m.R_p);
  vec3 rho_a = densities(m, h_a);
  bool lit_a = sunlit(q_a, b_sun0);
  vec3 tau_sun_a = lit_a ? optical_depth_lookup(transmittance_table, m, q_a, b_sun0) : vec3(0.0);
#if ATMOS_SCATTERING == 1
  float r_a = sqrt(m.R_p * m.R_p + max(q_a, 0.0));
  vec3 J_a = multiple_source(multiple_table, mie_moments, m, rho_a, h_a, b0 / r_a, b_sun0 / r_a, mu);
#endif
  for (int k = 1; k <= SKY_VIEW_STEPS; ++k) {
    float t_b = sky_view_sample(k, L, t_low);
    float dt = t_b - t_a;
    float q_b = q0 + t_b * (2.0 * b0 + t_b);
    float h_b = sample_height(q_b, m.R_p);
    vec3 rho_b = densities(m, h_b);
    float b_sun = b_sun0 + t_b * mu;
    bool lit_b = sunlit(q_b, b_sun);
    vec3 tau_sun_b = lit_b ? optical_depth_lookup(transmittance_table, m, q_b, b_sun) : vec3(0.0);

    // The cell's density lengths: exponentials in t for Rayleigh and Mie, a trapezoid for ozone.
    vec3 x_R = vec3((h_b - h_a) / m.H_R), x_M = vec3((h_b - h_a) / m.H_M);
    vec3 cell_depths = dt * vec3(rho_a.x * exponential_mean(x_R, exp(-x_R)).x,
                                 rho_a.y * exponential_mean(x_M, exp(-x_M)).x, 0.5 * (rho_a.z + rho_b.z));
    vec3 tau_b = tau + optical_depth(m, cell_depths);

    // In-scattering rho_c T T_sun: one exponential per channel when both ends are lit.
    vec3 T_a = exp(-(tau + tau_sun_a)), T_b = exp(-(tau_b + tau_sun_b));
    if (lit_a && lit_b) {
      vec3 x_T = (tau_b - tau) + (tau_sun_b - tau_sun_a);
      S_R += dt * rho_a.x * T_a * exponential_mean(x_R + x_T, exp(-(x_R + x_T)));
      S_M += dt * rho_a.y * T_a * exponential_mean(x_M + x_T, exp(-(x_M + x_T)));
    } else if (lit_a || lit_b) {
      // A shadow edge inside the cell: the trapezoid of the lit end and zero.
      S_R += 0.5 * dt * (lit_a ? rho_a.x * T_a : rho_b.x * T_b);
      S_M += 0.5 * dt * (lit_a ? rho_a.y * T_a : rho_b.y * T_b);
    }
#if ATMOS_SCATTERING == 1
    // The orders >= 2: J T, exponential per channel where both ends are positive (J is clipped at 0).
    float r_b = sqrt(m.R_p * m.R_p + max(q_b, 0.0));
    vec3 J_b = multiple_source(multiple_table, mie_moments, m, rho_b, h_b, (b0 + t_b) / r_b, b_sun / r_b, mu);
    vec3 f_a = J_a * exp(-tau), f_b = J_b * exp(-tau_b);
    bvec3 positive = greaterThan(min(f_a, f_b), vec3(1e-30));
    vec3 ratio = mix(vec3(1.0), f_b / max(f_a, vec3(1e-30)), positive);
    vec3 x_J = -log(ratio);
    multiple += mix(0.5 * dt * (f_a + f_b), dt * f_a * exponential_mean(x_J, ratio), positive);
    J_a = J_b;
#endif
    tau = tau_b;
    t_a = t_b;
    h_a = h_b;
    rho_a = rho_b;
    lit_a = lit_b;
    tau_sun_a = tau_sun_b;
  }
  vec3 transmittance = exp(-tau);

  // The ground at z = x(L): its own radiance and the sunlight (and, with ATMOS_SCATTERING 1, the
  // skylight) it reflects, attenuated on the way to the camera.
  vec3 surface = vec3(0.0);
  if (ground) {
    float b_sun_ground = b_sun0 + L * mu;  // z.s
    float cos_sun = clamp(b_sun_ground / m.R_p, 0.0, 1.0);
    vec3 sun_transmittance = table_sun_transmittance(transmittance_table, m, 0.0, b_sun_ground);
    vec3 reflected = atmosphere.surface_albedo / PI * cos_sun * sun_transmittance;
#if ATMOS_SCATTERING == 1
    reflected += atmosphere.surface_albedo / PI
                 * sky_view_ground_irradiance(irradiance_table, m, clamp(b_sun_ground / m.R_p, -1.0, 1.0));
#endif
    surface = (atmosphere.surface_color + atmosphere.sun_intensity * reflected) * transmittance;
    transmittance = vec3(0.0);
  }
  rayleigh = vec4(sky_view_encode(S_R), transmittance.r);
  mie = vec4(sky_view_encode(S_M), transmittance.g);
  rest = vec4(sky_view_encode(atmosphere.sun_intensity * multiple + surface), transmittance.b);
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
vec4 sky_view_bilinear(sampler2D table, float x, float y, int row0) {
  float fx = clamp(x, 0.0, float(SKY_VIEW_WIDTH - 1));
  float fy = clamp(y, 0.0, float(SKY_VIEW_HALF - 1));
  int i = min(int(fx), SKY_VIEW_WIDTH - 2);
  int j = min(int(fy), SKY_VIEW_HALF - 2);
  float ax = fx - float(i), ay = fy - float(j);
  vec4 low = mix(texelFetch(table, ivec2(i, row0 + j), 0), texelFetch(table, ivec2(i + 1, row0 + j), 0), ax);
  vec4 high = mix(texelFetch(table, ivec2(i, row0 + j + 1), 0), texelFetch(table, ivec2(i + 1, row0 + j + 1), 0), ax);
  return mix(low, high, ay);
}

/*
 * sky_view_radiance: radiance and background transmittance along a view ray from the camera, as
 * integrate_ray returns them (with ATMOS_SCATTERING 1: plus multiple_scattering_view's), from the
 * sky-view table. A ray that misses the atmosphere gets no light and transmittance 1; the others
 * read the half their ray-sphere test (ray_setup's: the planet ahead, or the camera on it looking
 * down) puts them in, at the table coordinates of their direction, and the phases at d.s.
 */
vec3 sky_view_radiance(AtmosphereParameters atmosphere, vec3 camera, vec3 direction, vec3 sun,
                       sampler2D rayleigh_table, sampler2D mie_table, sampler2D rest_table, out vec3 transmittance) {
  Medium m = medium_from(atmosphere);
  float b = dot3(camera, direction);
  float t_in, t_out;
  bool hit_atmosphere = ray_sphere(b, norm2_minus_square(camera, m.R_a), t_in, t_out) && t_out > 0.0;
  if (!hit_atmosphere) {
    transmittance = vec3(1.0);
    return vec3(0.0);
  }
  float c_planet = norm2_minus_square(camera, m.R_p);
  float t_ground, t_ground_far;
  bool hit_planet = ray_sphere(b, c_planet, t_ground, t_ground_far);
  bool ground = (hit_planet && t_ground > 0.0) || (c_planet <= 0.0 && b < 0.0);

  SkyViewFrame f = sky_view_frame(m, camera, sun);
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
  vec4 R = sky_view_bilinear(rayleigh_table, x, y, row0);
  vec4 M = sky_view_bilinear(mie_table, x, y, row0);
  vec4 rest = sky_view_bilinear(rest_table, x, y, row0);
  float nu = clamp(dot3(direction, sun), -1.0, 1.0);
  transmittance = ground ? vec3(0.0) : vec3(R.a, M.a, rest.a);
  return atmosphere.sun_intensity * (m.K_R * phase_function(nu, 0.0) * sky_view_decode(R.rgb)
                                     + atmosphere.K_M * phase_function(nu, atmosphere.g) * sky_view_decode(M.rgb))
         + sky_view_decode(rest.rgb);
}
