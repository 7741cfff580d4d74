/**
 * atmos/glsl/atmosphere.glsl: single scattering along one view ray, O'Neil (GPU Gems 2,
 * ch. 16) after Nishita 1993, in GLSL.
 *
 * This file is the GLSL twin of the atmos/_integrator/ package: the same function, integrate_ray,
 * evaluated by the same formulas in the same order, so that a shader built from it and the
 * JAX renderer agree to float32 rounding (tests/test_glsl.py renders both and compares).
 * Read the two side by side: each block below says which Python lines it mirrors.
 *
 * It is a library: it declares no uniforms and no entry point, and it is not compiled on its
 * own. atmos/_glsl.py (atmos.generate_shader, `atmos export`) puts in front of it the
 * `#version` line and the parameter block generated from the schema (atmos/_schema.py):
 * the struct AtmosphereParameters, one member per schema row, filled from uniforms u_<key>
 * or, for baked exports, from constants, and after it a main() for each target.
 *
 * Notation (as in the Python module docstring). The view ray is x(t) = o + t d with unit
 * d, the sun direction s is a unit vector towards the sun. The planet is the sphere of
 * radius R_p centred at the origin, the atmosphere the shell up to R_a. At height
 * h = |x| - R_p the density of component c in {R (Rayleigh), M (Mie)} is
 * rho_c = exp(-h / H_c). The radiance reaching the camera is
 *
 *   I(lambda) = I_s sum_c K_c(lambda) F(d.s, g_c)
 *                 integral_{t0}^{t1} rho_c(x) exp(-tau(x, x_sun) - tau(x(t0), x)) dt
 *             + [ray ends on the planet] I_e exp(-tau(x(t0), x(t1))),
 *
 * with optical depth tau(A, B) = integral_A^B beta_R(lambda) rho_R + beta_M rho_M ds,
 * beta_R = 4 pi K_R / lambda^4, beta_M = 4 pi K_M, K_R(lambda) = K_R / lambda^4,
 * K_M(lambda) = K_M, g_R = 0, g_M = g, and x_sun the point where the sun ray from x leaves
 * the atmosphere. A sample whose sun ray hits the planet is in its shadow: it adds nothing.
 *
 * Units are the schema's: lengths in km (or any unit, as long as radii, scale heights and
 * K_R, K_M agree), wavelengths in micrometres.
 *
 * Three things differ from the Python text, not in value:
 *
 *  - JAX evaluates all samples of a ray as arrays (a cumulative sum, sums over axes); here
 *    they are loops with running sums. Sums of the same terms in another order differ by
 *    a few float32 ulps, which is all the tests allow for.
 *  - JAX guards every sqrt with a "double where" so that *derivatives* stay finite on
 *    branches it discards. A shader needs no derivatives: sqrt(max(x, 0)) has the same
 *    value, and a ray that misses the atmosphere simply returns early, with the value the
 *    Python code computes for it through its empty segment (no light, transmittance 1).
 *  - The ray-sphere discriminant and the dot products are written with mad(a, b, c) =
 *    a * b + c, so that they can be evaluated with one rounding, as XLA does (see
 *    "Multiply-adds").
 *
 * Powers are spelled out as products: GLSL's pow(x, y) is exp2(y log2(x)), whose error on
 * many GPUs (and on Mesa's llvmpipe) is far above an ulp; x^1.5 = x sqrt(x) and
 * x^-4 = 1 / (x^2)^2 agree with XLA's pow to an ulp or two.
 *
 * Loops: the step counts are run-time values (uniforms), but WebGL2 and some drivers want
 * loops bounded by compile-time constants, so every loop runs to MAX_VIEW_STEPS or
 * MAX_SUN_STEPS and breaks at the requested count. atmos/_glsl.py defines them (512 and
 * 256) before this file; atmos refuses larger step counts for the GLSL backend.
 */

#ifndef MAX_VIEW_STEPS
#define MAX_VIEW_STEPS 512
#endif
#ifndef MAX_SUN_STEPS
#define MAX_SUN_STEPS 256
#endif

/*
 * Multiply-adds
 * -------------
 *
 * Float32 leaves one place where a single rounding shows: the discriminant b^2 - c of a
 * ray-sphere test, a difference of two numbers near |o|^2 (an ulp of 4.8e8 km^2 is 32 km^2
 * for a camera at 21 896 km). Its error moves the segment ends and so the segment start
 * x_0, and with it every height; a metre of height is 8e-4 of a Mie density with
 * H_M = 1.2 km. XLA, which runs the JAX renderer, evaluates b * b - c as one fused
 * multiply-add (b^2 unrounded) on CPUs that have the instruction, and its dot products of
 * 3-vectors as a chain of them (x, then y, then z). Here they are mad(b, b, -c) and
 * dot3(a, b). By default mad(a, b, c) is a * b + c, which the GPU compiler may fuse (most
 * do). Defining ATMOS_EXACT_FMA makes it a fused multiply-add whatever the compiler does,
 * through double precision (the product of two floats is exact in a double; needs
 * GL_ARB_gpu_shader_fp64): the headless parity tests do so, since Mesa's llvmpipe fuses
 * neither a * b + c nor GLSL 4's fma(). Elsewhere (the sample positions and heights)
 * fusing or not makes no measurable difference, and the code is the Python text.
 */
#ifdef ATMOS_EXACT_FMA
float mad(float a, float b, float c) { return float(double(a) * double(b) + double(c)); }
#else
float mad(float a, float b, float c) { return a * b + c; }
#endif

// a.b as XLA evaluates it: ((a.x b.x) + a.y b.y) + a.z b.z, each step a multiply-add.
float dot3(vec3 a, vec3 b) { return mad(a.z, b.z, mad(a.y, b.y, a.x * b.x)); }

// 4 pi, to double precision: the Python code multiplies float32 values by the Python float
// 4.0 * math.pi = 12.566370614359172, which is rounded to this float32.
const float FOUR_PI = 12.566370614359172;
const float PI = 3.141592653589793;

/*
 * Phase function
 * --------------
 *
 * Cornette-Shanks, as used by O'Neil (_integrator._phase.phase_function):
 *
 *   F(theta, g) = 3 (1 - g^2) / (2 (2 + g^2)) (1 + cos^2 theta) / (1 + g^2 - 2 g cos theta)^(3/2),
 *
 * normalised so that its integral over the sphere is 4 pi; g = 0 gives the Rayleigh phase
 * 3/4 (1 + mu^2). mu = cos theta is the cosine between the view direction and the direction
 * towards the sun. For |g| < 1 the denominator is at least (1 - |g|)^2 > 0: no guard. The
 * operations are the Python expression's, left to right, with x^1.5 as x sqrt(x).
 */
float phase_function(float mu, float g) {
  float g2 = g * g;
  float denominator = 1.0 + g2 - 2.0 * g * mu;
  return 1.5 * (1.0 - g2) / (2.0 + g2) * (1.0 + mu * mu) / (denominator * sqrt(denominator));
}

/*
 * Ray-sphere intersection
 * -----------------------
 *
 * The ray o + t d (|d| = 1) meets the sphere |x| = R where t^2 + 2 b t + c = 0, with
 * b = o.d and c = |o|^2 - R^2 (_integrator._geometry.ray_sphere). The roots are -b -/+ sqrt(b^2 - c):
 * the one of larger magnitude is formed without cancellation and the other as c over it
 * (their product is c), so that a root a few metres away is exact even when |b| is
 * thousands of km. The result says whether the line crosses the sphere (a tangent or a
 * miss is not a hit); t_near and t_far are then both -b.
 */
bool ray_sphere(float b, float c, out float t_near, out float t_far) {
  float disc = mad(b, b, -c);
  float root = sqrt(max(disc, 0.0));
  float big = b < 0.0 ? -b + root : -b - root;
  float small = big != 0.0 ? c / big : 0.0;
  bool hit = disc > 0.0;
  t_near = hit ? (b < 0.0 ? small : big) : -b;
  t_far = hit ? (b < 0.0 ? big : small) : -b;
  return hit;
}

/*
 * |x|^2 - R^2 without cancellation (_integrator._geometry.norm2_minus_square)
 * -----------------------------------------------------------------
 *
 * For a camera metres above the ground the two terms are ~4e7 km^2 and their float32
 * difference is off by several km^2, which moves the ground hit of a low ray by tens of
 * percent. Each factor is split into halves of its mantissa (Veltkamp: hi = (4097 x) -
 * ((4097 x) - x)), whose products are exact in float32, and the large products are added
 * with TwoSum, which keeps the rounding error of each addition.
 */
vec2 split_float(float x) {
  float scaled = 4097.0 * x;
  float hi = scaled - (scaled - x);
  return vec2(hi, x - hi);
}

vec2 two_sum(float a, float b) {
  float s = a + b;
  float b_virtual = s - a;
  return vec2(s, (a - (s - b_virtual)) + (b - b_virtual));
}

float norm2_minus_square(vec3 x, float radius) {
  vec2 sx = split_float(x.x), sy = split_float(x.y), sz = split_float(x.z), sr = split_float(radius);
  vec2 acc = two_sum(sx.x * sx.x, sy.x * sy.x);
  vec2 next = two_sum(acc.x, sz.x * sz.x);
  float error = acc.y + next.y;
  next = two_sum(next.x, -(sr.x * sr.x));
  error += next.y;
  float small = ((2.0 * sx.x * sx.y + 2.0 * sy.x * sy.y) + 2.0 * sz.x * sz.y)
              + ((sx.y * sx.y + sy.y * sy.y) + sz.y * sz.y) + (-2.0 * sr.x * sr.y) + (-(sr.y * sr.y));
  return next.x + (error + small);
}

/*
 * Height r - R_p from q = r^2 - R_p^2 (_integrator._density._altitude), without the cancellation of
 * sqrt(r^2) - R_p: float32 resolves r at Earth radius only to 0.5 m, q / (r + R_p) to
 * float32 rounding of the height itself.
 */
float altitude(float q, float R_p) {
  return q / (sqrt(max(R_p * R_p + q, 0.0)) + R_p);
}

// The height of a sample for its density (_integrator._density._height): at least 0, so that a sample
// that rounding puts below the surface gets no density above the surface's (exp(-h / H) would
// overflow for a small H).
float sample_height(float q, float R_p) {
  return max(altitude(q, R_p), 0.0);
}

/*
 * The view segment (_integrator._ray._ray_setup)
 * -----------------------------------------
 *
 * [t_near, t_near + segment_length] along o + t d. The ray meets the atmosphere if the line
 * crosses its sphere and the far crossing is ahead of the origin (the return value). The
 * camera is outside the planet, so both planet roots have one sign: t_ground > 0 means the
 * planet is ahead, and the segment then ends on it (hit_planet). A segment starts at the
 * origin if the camera is inside the atmosphere (t_in < 0).
 */
bool view_segment(float R_p, float R_a, vec3 origin, vec3 direction, out bool hit_planet, out float t_near,
                  out float segment_length) {
  float b = dot3(origin, direction);
  float t_in, t_out;
  bool hit_atmosphere = ray_sphere(b, norm2_minus_square(origin, R_a), t_in, t_out);
  hit_atmosphere = hit_atmosphere && t_out > 0.0;
  float t_ground, t_ground_far;
  float c_planet = norm2_minus_square(origin, R_p);
  hit_planet = ray_sphere(b, c_planet, t_ground, t_ground_far);
  // A camera on the surface in float32 (c_planet <= 0) looking down sees the ground at t = 0:
  // an empty segment, the surface term only.
  bool on_surface = c_planet <= 0.0 && b < 0.0;
  hit_planet = hit_atmosphere && ((hit_planet && t_ground > 0.0) || on_surface);
  if (on_surface) t_ground = 0.0;
  t_near = max(t_in, 0.0);
  float t_end = hit_planet ? t_ground : t_out;
  segment_length = t_end - t_near;
  return hit_atmosphere;
}

/*
 * The radiance from the in-scattering integrals and the whole segment's optical depth
 * (_integrator._ray._integrate, both quadratures): the integrals weighted by the scattering
 * constants and the phases (g_R = 0, g_M = g). A ray that ends on the planet adds the
 * surface's own radiance I_e, attenuated on its way to the camera, and hides whatever is
 * behind (transmittance 0).
 */
vec3 finish_ray(AtmosphereParameters atmosphere, bool hit_planet, float mu, vec3 K_R, vec3 scattered_R,
                vec3 scattered_M, vec3 total_depth, out vec3 transmittance) {
  // d.s may exceed 1 by an ulp: the phase function sees a cosine.
  float mu_phase = clamp(mu, -1.0, 1.0);
  vec3 in_scattered = atmosphere.sun_intensity *
      (K_R * phase_function(mu_phase, 0.0) * scattered_R
       + atmosphere.K_M * phase_function(mu_phase, atmosphere.g) * scattered_M);
  vec3 view_transmittance = exp(-total_depth);
  vec3 surface = hit_planet ? atmosphere.surface_color * view_transmittance : vec3(0.0);
  transmittance = hit_planet ? vec3(0.0) : view_transmittance;
  return in_scattered + surface;
}

/*
 * integrate_ray
 * -------------
 *
 * Radiance and background transmittance along one ray (_integrator._ray.integrate_ray).
 *
 *   atmosphere      the parameters (schema keys as members)
 *   origin          ray origin, outside the planet (in space or in the atmosphere)
 *   direction       unit view direction
 *   sun             unit direction towards the sun
 *   view_steps      midpoint cells on the view segment, 1 to MAX_VIEW_STEPS (clamped)
 *   sun_steps       midpoint cells on each sun ray, 1 to MAX_SUN_STEPS (clamped)
 *   transmittance   (out) RGB transmittance of whatever lies behind the atmosphere along
 *                   the ray: 1 for a miss, exp(-tau) through the atmosphere, 0 where the
 *                   opaque planet is hit. Composite as radiance + transmittance * background.
 *
 * Returns the RGB radiance, in the units of sun_intensity.
 */
vec3 integrate_ray(AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun,
                   int view_steps, int sun_steps, out vec3 transmittance) {
  // Step counts outside [1, MAX] are taken as the nearest bound (Python refuses them).
  view_steps = clamp(view_steps, 1, MAX_VIEW_STEPS);
  sun_steps = clamp(sun_steps, 1, MAX_SUN_STEPS);
  float R_p = atmosphere.planet_radius;
  float R_a = atmosphere.atmosphere_radius;
  float H_R = atmosphere.H_R;
  float H_M = atmosphere.H_M;

  // A miss: Python integrates an empty segment, whose sums all vanish: no light, and the
  // background is seen unattenuated.
  bool hit_planet;
  float t_near, segment_length;
  if (!view_segment(R_p, R_a, origin, direction, hit_planet, t_near, segment_length)) {
    transmittance = vec3(1.0);
    return vec3(0.0);
  }
  float ds = segment_length / float(view_steps);

  /*
   * Samples are placed relative to the segment start x_0 = o + t_near d rather than to the
   * camera, and carry q = |x|^2 - R_p^2 rather than |x|^2, so that heights are accurate to
   * float32 rounding of the height, not of the radius. Sample i sits at the midpoint of its
   * cell, t_i = L (i + 1/2) / V from x_0, and its q needs no vector arithmetic:
   *
   *   q_i = |x_0 + t_i d|^2 - R_p^2 = q_0 + t_i (2 x_0.d + t_i).
   *
   * Likewise x_i.s = x_0.s + t_i d.s, the b of the sun ray from x_i.
   */
  vec3 x0 = origin + t_near * direction;
  float b0 = dot3(x0, direction);
  float q0 = norm2_minus_square(x0, R_p);
  float mu = dot3(direction, sun);
  float b_sun_x0 = dot3(x0, sun);

  /*
   * Per-channel constants (computed once; the Python code forms them after the loops, the
   * values are the same): K_R(lambda) = K_R / lambda^4, beta = 4 pi K.
   */
  vec3 lambda2 = atmosphere.wavelengths * atmosphere.wavelengths;
  vec3 inv_lambda4 = 1.0 / (lambda2 * lambda2);
  vec3 K_R = atmosphere.K_R * inv_lambda4;
  float K_M = atmosphere.K_M;
  vec3 beta_R = FOUR_PI * K_R;
  float beta_M = FOUR_PI * K_M;

  // Running sums over the view samples: densities (for the view optical depth), and the
  // density-weighted attenuation of each component (the in-scattering integrals).
  float density_sum_R = 0.0;
  float density_sum_M = 0.0;
  vec3 scattered_sum_R = vec3(0.0);
  vec3 scattered_sum_M = vec3(0.0);

  for (int i = 0; i < MAX_VIEW_STEPS; ++i) {
    if (i >= view_steps) break;
    float t = segment_length * ((float(i) + 0.5) / float(view_steps));
    float q_view = q0 + t * (2.0 * b0 + t);
    float h_view = sample_height(q_view, R_p);
    float rho_R = exp(-h_view / H_R);
    float rho_M = exp(-h_view / H_M);

    /*
     * Density lengths (integral of rho ds) from the segment start to the sample: the
     * running midpoint sum of the densities already sampled plus half of the sample's own
     * cell, Delta (sum_{j<i} rho_j + rho_i / 2). Like the midpoint rule itself this is
     * second-order accurate, and it needs no inner loop. Python: ds * (cumsum(rho) - rho/2);
     * density_sum is that cumsum.
     */
    density_sum_R += rho_R;
    density_sum_M += rho_M;
    float view_depth_R = ds * (density_sum_R - 0.5 * rho_R);
    float view_depth_M = ds * (density_sum_M - 0.5 * rho_M);

    /*
     * The shadow test. The sun ray x_i + u s meets the planet ahead (u > 0) exactly when
     * it heads down, x_i.s < 0, and passes within R_p of the centre,
     * (x_i.s)^2 > |x_i|^2 - R_p^2 = q_i. Such a sample is in the planet's shadow: its
     * attenuation is 0, and its sun ray is not marched (Python gives it a zero-length one;
     * either way it contributes nothing). Its density still counts in the view depth.
     */
    float b_sun = b_sun_x0 + t * mu;
    bool in_shadow = b_sun < 0.0 && b_sun * b_sun > q_view;
    if (in_shadow) continue;

    /*
     * The sun ray from x_i to where it leaves the atmosphere, t_exit (the far root; it is
     * >= 0 for points inside the atmosphere, the max only guards rounding), in sun_steps
     * midpoint cells. Heights come from q = q_i + u (2 x_i.s + u), as on the view ray, and
     * |x_i|^2 - R_a^2 = q_i - (R_a - R_p)(R_a + R_p).
     */
    float t_enter_unused, t_exit;
    ray_sphere(b_sun, q_view - (R_a - R_p) * (R_a + R_p), t_enter_unused, t_exit);
    float sun_length = max(t_exit, 0.0);
    float sun_density_R = 0.0;
    float sun_density_M = 0.0;
    for (int j = 0; j < MAX_SUN_STEPS; ++j) {
      if (j >= sun_steps) break;
      float t_sun = sun_length * ((float(j) + 0.5) / float(sun_steps));
      float h_sun = sample_height(q_view + t_sun * (2.0 * b_sun + t_sun), R_p);
      sun_density_R += exp(-h_sun / H_R);
      sun_density_M += exp(-h_sun / H_M);
    }
    float sun_ds = sun_length / float(sun_steps);
    float sun_depth_R = sun_ds * sun_density_R;
    float sun_depth_M = sun_ds * sun_density_M;

    /*
     * Optical depth camera -> x_i -> sun, turned into per-channel extinction only here:
     * the loops carry two density lengths instead of six optical depths, and evaluate two
     * exponentials per sample, not six.
     */
    vec3 tau = beta_R * (view_depth_R + sun_depth_R) + beta_M * (view_depth_M + sun_depth_M);
    vec3 attenuation = exp(-tau);
    scattered_sum_R += rho_R * attenuation;
    scattered_sum_M += rho_M * attenuation;
  }

  /*
   * The in-scattering integrals are the midpoint sums Delta sum_i rho_c,i exp(-tau_i); the
   * whole-segment optical depth is the plain midpoint sum of the densities.
   */
  vec3 total_depth = beta_R * (ds * density_sum_R) + beta_M * (ds * density_sum_M);
  return finish_ray(atmosphere, hit_planet, mu, K_R, ds * scattered_sum_R, ds * scattered_sum_M, total_depth,
                    transmittance);
}

/*
 * The "gauss" quadrature (_integrator._gauss._view_gauss and its helpers)
 * ================================================================
 *
 * The same integrals with the shadow boundary found in closed form, Gauss-Legendre nodes
 * on the lit pieces of the view segment, and optical depths as line integrals in the
 * variable w where the height above the line's closest approach p is exactly H w^2 (see
 * the Python module docstring, items 1-3).
 *
 * Gauss-Legendre nodes. Python takes them from numpy (leggauss, float64); here node k of n
 * is found by Newton's method on the Legendre polynomial P_n from the classical first
 * guess cos(pi (k + 3/4) / (n + 1/2)), which converges to float32 precision in a few
 * steps; the weight is 2 / ((1 - x^2) P_n'(x)^2). Nodes are returned in increasing order,
 * as numpy's.
 */
#ifndef MAX_GAUSS_SUN_STEPS
#define MAX_GAUSS_SUN_STEPS 64
#endif

void gauss_legendre_node(int n, int k, out float node, out float weight) {
  // Node n - 1 - k of the decreasing cosines is node k of the increasing order.
  float x = cos(PI * (float(n - 1 - k) + 0.75) / (float(n) + 0.5));
  float derivative = 1.0;
  for (int iteration = 0; iteration < 6; ++iteration) {
    // P_n(x) and P_{n-1}(x) by the three-term recurrence.
    float p0 = 1.0, p1 = x;
    for (int j = 2; j <= MAX_VIEW_STEPS; ++j) {
      if (j > n) break;
      float p2 = (float(2 * j - 1) * x * p1 - float(j - 1) * p0) / float(j);
      p0 = p1;
      p1 = p2;
    }
    derivative = float(n) * (x * p1 - p0) / (x * x - 1.0);
    x -= p1 / derivative;
  }
  node = x;
  weight = 2.0 / ((1.0 - x * x) * derivative * derivative);
}

// The sun-ray (and view-line) nodes, computed once per ray for all its line integrals.
float g_line_nodes[MAX_GAUSS_SUN_STEPS];
float g_line_weights[MAX_GAUSS_SUN_STEPS];

const float Z_SCALE = 0.5;

float to_z(float w) {
  float kw = Z_SCALE * w;
  return kw / sqrt(1.0 + kw * kw);
}

/*
 * Density length with scale height H from a point with q = r^2 - R_p^2 to the top of the
 * atmosphere along a direction with b = x.u (_integrator._gauss._line_depth_gauss). Along the
 * line r(w) = p + H w^2 with p its closest approach to the centre; the nodes are spread in
 * z = k (w - c) / sqrt(1 + k^2 (w - c)^2), k = 1/2, about the interval's densest point c.
 */
float line_depth_gauss(float q, float b, float H, float R_p, float R_a, int steps) {
  float r = R_p + sample_height(q, R_p);  // >= R_p: the point is lit, so outside the planet
  float p2_minus = q - b * b;  // p^2 - R_p^2
  float p = sqrt(max(R_p * R_p + p2_minus, 0.0));
  float p_altitude = p2_minus / (p + R_p);
  float w_lo = max(b / sqrt(H * (r + p)), -4.0);
  float w_hi = min(sqrt(max((R_a - R_p - p_altitude) / H, 0.0)), sqrt(max(w_lo, 0.0) * max(w_lo, 0.0) + 16.0));
  w_hi = max(w_hi, w_lo);
  float c = clamp(0.0, w_lo, w_hi);
  float z_lo = to_z(w_lo - c), z_hi = to_z(w_hi - c);
  float centre = 0.5 * (z_hi + z_lo), half_width = 0.5 * (z_hi - z_lo);
  float total = 0.0;
  for (int k = 0; k < MAX_GAUSS_SUN_STEPS; ++k) {
    if (k >= steps) break;
    float z = centre + half_width * g_line_nodes[k];
    float inv = inversesqrt(1.0 - z * z);  // sqrt(1 + k^2 (w - c)^2)
    float w = c + z * inv / Z_SCALE;
    float height_above_p = H * w * w;
    float r_w = p + height_above_p;
    float dt_dz = (2.0 * H * r_w) * inversesqrt(H * (p + r_w)) * (inv * inv * inv / Z_SCALE);
    total += g_line_weights[k] * exp(-max(p_altitude + height_above_p, 0.0) / H) * dt_dz;
  }
  return half_width * total;
}

/*
 * The stretch [t_a, t_b] of the view segment from x_0 in the planet's shadow, (L, L) when
 * there is none (_integrator._geometry._shadow_interval): inside the cylinder
 * f(t) = A t^2 + 2 B t + C < 0, A = 1 - mu^2, B = x_0.d - mu x_0.s, C = q_0 - (x_0.s)^2, on
 * its night side x.s = x_0.s + mu t < 0.
 */
void shadow_interval(float b0, float q0, float b_sun0, float mu, float R_p, float L, out float t_a, out float t_b) {
  float A = 1.0 - mu * mu;
  float B = b0 - mu * b_sun0;
  float C = q0 - b_sun0 * b_sun0;
  float disc = B * B - A * C;
  bool crosses = disc > 0.0 && A > 1e-6;
  float root = sqrt(max(disc, 0.0));
  float q = -(B + (B < 0.0 ? -root : root));
  float t1 = crosses ? q / A : 0.0;
  float t2 = q != 0.0 ? C / q : 0.0;
  float lo = min(t1, t2), hi = max(t1, t2);
  float t_cross = mu != 0.0 ? -b_sun0 / mu : 0.0;
  if (mu < 0.0) lo = max(lo, t_cross);
  if (mu > 0.0) hi = min(hi, t_cross);
  bool night = mu == 0.0 ? b_sun0 < 0.0 : true;
  lo = clamp(lo, 0.0, L);
  hi = clamp(hi, 0.0, L);
  bool shadowed = crosses && night && hi > lo;
  t_a = shadowed ? lo : L;
  t_b = shadowed ? hi : L;
}

/*
 * Density lengths (Rayleigh, Mie) from t = a to t = b on the view ray, by 4-point
 * Gauss-Legendre: the gaps between neighbouring view nodes are short (_integrator._gauss._view_gauss,
 * gap).
 */
const float GAP_X[4] = float[4](-0.8611363115940526, -0.33998104358485626, 0.33998104358485626, 0.8611363115940526);
const float GAP_W[4] = float[4](0.34785484513745385, 0.6521451548625461, 0.6521451548625461, 0.34785484513745385);

vec2 view_gap(float a, float b, float q0, float b0, float R_p, float H_R, float H_M) {
  vec2 total = vec2(0.0);
  for (int k = 0; k < 4; ++k) {
    float t = 0.5 * (a + b) + 0.5 * (b - a) * GAP_X[k];
    float h = sample_height(q0 + t * (2.0 * b0 + t), R_p);
    total += GAP_W[k] * vec2(exp(-h / H_R), exp(-h / H_M));
  }
  return 0.5 * (b - a) * total;
}

vec3 integrate_ray_gauss(AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun,
                         int view_steps, int sun_steps, out vec3 transmittance) {
  view_steps = clamp(view_steps, 1, MAX_VIEW_STEPS);
  sun_steps = clamp(sun_steps, 1, MAX_GAUSS_SUN_STEPS);
  float R_p = atmosphere.planet_radius;
  float R_a = atmosphere.atmosphere_radius;
  float H_R = atmosphere.H_R;
  float H_M = atmosphere.H_M;

  // The view segment and x_0, as in integrate_ray.
  bool hit_planet;
  float t_near, L;
  if (!view_segment(R_p, R_a, origin, direction, hit_planet, t_near, L)) {
    transmittance = vec3(1.0);
    return vec3(0.0);
  }
  vec3 x0 = origin + t_near * direction;
  float b0 = dot3(x0, direction);
  float q0 = norm2_minus_square(x0, R_p);
  float mu = dot3(direction, sun);
  float b_sun0 = dot3(x0, sun);

  vec3 lambda2 = atmosphere.wavelengths * atmosphere.wavelengths;
  vec3 K_R = atmosphere.K_R * (1.0 / (lambda2 * lambda2));
  float K_M = atmosphere.K_M;
  vec3 beta_R = FOUR_PI * K_R;
  float beta_M = FOUR_PI * K_M;

  for (int k = 0; k < MAX_GAUSS_SUN_STEPS; ++k) {
    if (k >= sun_steps) break;
    gauss_legendre_node(sun_steps, k, g_line_nodes[k], g_line_weights[k]);
  }

  // The view nodes, shared between the lit pieces before and after the shadow in
  // proportion to their lengths (at least one each when both exist).
  float t_a, t_b;
  shadow_interval(b0, q0, b_sun0, mu, R_p, L, t_a, t_b);
  float lit_before = t_a, lit_after = L - t_b;
  float total_lit = lit_before + lit_after;
  int share = int(floor(float(view_steps) * (total_lit != 0.0 ? lit_before / total_lit : 0.0) + 0.5));
  if (view_steps > 1) share = clamp(share, 1, view_steps - 1);
  int n_before = lit_after > 0.0 ? (lit_before > 0.0 ? share : 0) : view_steps;

  // Across the shadowed stretch the view density lengths come from differences of line
  // depths, towards the camera for rays that end on the ground (so the line never dips
  // below it), away from it otherwise: depth(t) = sign (D(x_0) - D(x(t))).
  float sign_line = hit_planet ? -1.0 : 1.0;
  float q_a = q0 + t_a * (2.0 * b0 + t_a), q_b = q0 + t_b * (2.0 * b0 + t_b);
  vec2 line_start = vec2(line_depth_gauss(q0, sign_line * b0, H_R, R_p, R_a, sun_steps),
                         line_depth_gauss(q0, sign_line * b0, H_M, R_p, R_a, sun_steps));
  vec2 line_a = vec2(line_depth_gauss(q_a, sign_line * (b0 + t_a), H_R, R_p, R_a, sun_steps),
                     line_depth_gauss(q_a, sign_line * (b0 + t_a), H_M, R_p, R_a, sun_steps));
  vec2 line_b = vec2(line_depth_gauss(q_b, sign_line * (b0 + t_b), H_R, R_p, R_a, sun_steps),
                     line_depth_gauss(q_b, sign_line * (b0 + t_b), H_M, R_p, R_a, sun_steps));
  // Density lengths are >= 0 (a difference of two line depths may round below).
  vec2 depth_at_t_b = max(sign_line * (line_start - line_b), vec2(0.0));
  vec2 shadow = max(sign_line * (line_a - line_b), vec2(0.0));

  vec3 scattered_R = vec3(0.0);
  vec3 scattered_M = vec3(0.0);
  vec2 depth = vec2(0.0);  // Rayleigh, Mie density lengths from x_0 to the current node
  float t_prev = 0.0;
  for (int i = 0; i < MAX_VIEW_STEPS; ++i) {
    if (i >= view_steps) break;
    bool after = i >= n_before;
    int k = after ? i - n_before : i;
    int n = after ? view_steps - n_before : n_before;
    float start = after ? t_b : 0.0;
    float half_length = 0.5 * (after ? lit_after : lit_before);
    float node, weight;
    gauss_legendre_node(n, k, node, weight);
    float t = start + half_length * (1.0 + node);
    weight *= half_length;
    // The running sum over the gaps between nodes; the first node after the shadow starts
    // again from the line-depth value at t_b.
    bool crossing = i == n_before;
    depth = (crossing ? depth_at_t_b : depth) + view_gap(crossing ? t_b : t_prev, t, q0, b0, R_p, H_R, H_M);
    t_prev = t;
    float q = q0 + t * (2.0 * b0 + t);
    float h = sample_height(q, R_p);
    float rho_R = exp(-h / H_R);
    float rho_M = exp(-h / H_M);
    float b_sun = b_sun0 + t * mu;
    if (b_sun < 0.0 && b_sun * b_sun > q) continue;  // in the planet's shadow
    float sun_R = line_depth_gauss(q, b_sun, H_R, R_p, R_a, sun_steps);
    float sun_M = line_depth_gauss(q, b_sun, H_M, R_p, R_a, sun_steps);
    vec3 attenuation = exp(-(beta_R * (depth.x + sun_R) + beta_M * (depth.y + sun_M)));
    scattered_R += (weight * rho_R) * attenuation;
    scattered_M += (weight * rho_M) * attenuation;
  }
  // The rest of the last piece, and the shadowed stretch if it runs to the end.
  depth += view_gap(t_prev, n_before < view_steps ? L : t_a, q0, b0, R_p, H_R, H_M);
  if (n_before >= view_steps) depth += shadow;
  return finish_ray(atmosphere, hit_planet, mu, K_R, scattered_R, scattered_M, beta_R * depth.x + beta_M * depth.y,
                    transmittance);
}

/*
 * integrate_ray with the quadrature chosen by its index in atmos.QUADRATURES: 0 midpoint,
 * 1 gauss. Shaders pass the compile-time constant ATMOS_QUADRATURE, so that the compiler
 * drops the other scheme (a shader holding both runs the midpoint scheme at half speed on
 * llvmpipe).
 */
vec3 integrate_ray_with(int quadrature, AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun,
                        int view_steps, int sun_steps, out vec3 transmittance) {
  if (quadrature == 1) return integrate_ray_gauss(atmosphere, origin, direction, sun, view_steps, sun_steps, transmittance);
  return integrate_ray(atmosphere, origin, direction, sun, view_steps, sun_steps, transmittance);
}
