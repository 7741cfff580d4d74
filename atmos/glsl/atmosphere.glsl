/**
 * atmos/glsl/atmosphere.glsl: single scattering along one view ray, O'Neil (GPU Gems 2,
 * ch. 16) after Nishita 1993, in GLSL.
 *
 * This file is the GLSL twin of atmos/_integrator.py: the same function, integrate_ray,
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

/*
 * Phase function
 * --------------
 *
 * Cornette-Shanks, as used by O'Neil (_integrator.phase_function):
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
 * b = o.d and c = |o|^2 - R^2 (_integrator.ray_sphere). The roots are -b -/+ sqrt(b^2 - c):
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
 * |x|^2 - R^2 without cancellation (_integrator.norm2_minus_square)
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
 * Height r - R_p from q = r^2 - R_p^2 (_integrator._altitude), without the cancellation of
 * sqrt(r^2) - R_p: float32 resolves r at Earth radius only to 0.5 m, q / (r + R_p) to
 * float32 rounding of the height itself.
 */
float altitude(float q, float R_p) {
  return q / (sqrt(max(R_p * R_p + q, 0.0)) + R_p);
}

/*
 * integrate_ray
 * -------------
 *
 * Radiance and background transmittance along one ray (_integrator.integrate_ray).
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

  /*
   * The view segment [t_near, t_end]. The ray meets the atmosphere if the line crosses its
   * sphere and the far crossing is ahead of the origin. The camera is outside the planet,
   * so both planet roots have one sign: t_ground > 0 means the planet is ahead, and the
   * segment then ends on it. A segment starts at the origin if the camera is inside the
   * atmosphere (t_in < 0).
   */
  float b = dot3(origin, direction);
  float t_in, t_out;
  bool hit_atmosphere = ray_sphere(b, norm2_minus_square(origin, R_a), t_in, t_out);
  hit_atmosphere = hit_atmosphere && t_out > 0.0;
  float t_ground, t_ground_far;
  bool hit_planet = ray_sphere(b, norm2_minus_square(origin, R_p), t_ground, t_ground_far);
  hit_planet = hit_atmosphere && hit_planet && t_ground > 0.0;
  // A miss: Python integrates an empty segment, whose sums all vanish: no light, and the
  // background is seen unattenuated.
  if (!hit_atmosphere) {
    transmittance = vec3(1.0);
    return vec3(0.0);
  }
  float t_near = max(t_in, 0.0);
  float t_end = hit_planet ? t_ground : t_out;
  float segment_length = t_end - t_near;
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
    float h_view = altitude(q_view, R_p);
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
      float h_sun = altitude(q_view + t_sun * (2.0 * b_sun + t_sun), R_p);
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
   * The in-scattering integrals are the midpoint sums Delta sum_i rho_c,i exp(-tau_i),
   * weighted by the scattering constants and the phases (g_R = 0, g_M = g).
   */
  vec3 scattered_R = ds * scattered_sum_R;
  vec3 scattered_M = ds * scattered_sum_M;
  vec3 in_scattered = atmosphere.sun_intensity *
      (K_R * phase_function(mu, 0.0) * scattered_R + K_M * phase_function(mu, atmosphere.g) * scattered_M);

  /*
   * Whole-segment view transmittance: the plain midpoint sum of the densities. A ray that
   * ends on the planet adds the surface's own radiance I_e, attenuated on its way to the
   * camera, and hides whatever is behind (transmittance 0).
   */
  vec3 total_depth = beta_R * (ds * density_sum_R) + beta_M * (ds * density_sum_M);
  vec3 view_transmittance = exp(-total_depth);
  vec3 surface = hit_planet ? atmosphere.surface_color * view_transmittance : vec3(0.0);
  transmittance = hit_planet ? vec3(0.0) : view_transmittance;
  return in_scattered + surface;
}
