/**
 * atmos/glsl/atmosphere.glsl: light scattered in a planet's atmosphere along one view ray,
 * in GLSL: single scattering after O'Neil (GPU Gems 2, ch. 16) and Nishita 1993, with
 * absorption (Mie, an ozone layer) and a sunlit Lambertian ground; every higher order of
 * scattering by Hillaire's (2020) tables.
 *
 * This file and integrals.glsl are the GLSL twin of the atmos/_integrator/ package: the same
 * function, integrate_ray, evaluated by the same formulas in the same order, so that a shader
 * built from them and the JAX renderer agree to float32 rounding (tests/test_glsl.py renders
 * both and compares). Read them side by side: each block says which Python lines it mirrors.
 *
 * It is a library: it declares no uniforms and no entry point, and it is not compiled on its
 * own. atmos/_glsl/ (atmos.generate_shader, `atmos export`) puts in front of it the
 * `#version` line, the loop bounds and table sizes, and the parameter block generated from
 * the schema (atmos/_schema.py): the struct AtmosphereParameters, one member per schema row,
 * filled from uniforms u_<key> or, for baked exports, from constants, and after it a main()
 * for each target, or for each table pass (atmos._glsl.generate_table_shader).
 *
 * Contents, in the package's order (each heading names the Python module it mirrors):
 *
 *   Multiply-adds                    mad(), dot3(): XLA's single roundings
 *   Phase function                   _phase (and the medium's Mie phase, one lobe or two)
 *   Ray-sphere, |x|^2 - R^2          _geometry
 *   Heights, ozone, the medium       _density (Medium: extinction and scattering constants)
 *   The view segment                 _ray._ray_setup (needed by both schemes, so it comes first)
 *   The "midpoint" quadrature        _midpoint                                     } in
 *   The "gauss" quadrature           _gauss (nodes, line depths, the ozone line    } integrals.glsl,
 *                                    depth, view sums)                             } which follows
 *   One ray end to end               _ray (the lit ground, the radiance,           } this file
 *                                    integrate_ray)                                }
 *   Transmittance table              _transmittance (its texels, bilinear lookup)  } in tables.glsl,
 *   Multiple scattering              _multiple (Psi_lm, Mie moments and irradiance    } which follows
 *                                    texels, J, the view march)                      } integrals.glsl
 *
 * Notation (as in the Python package docstring). The view ray is x(t) = o + t d with unit
 * d, the sun direction s is a unit vector towards the sun. The planet is the sphere of
 * radius R_p centred at the origin, the atmosphere the shell up to R_a. At height
 * h = |x| - R_p the density of component c in {R (Rayleigh), M (Mie)} is
 * rho_c = exp(-h / H_c), and the ozone layer's is the tent rho_O = max(0, 1 - |h - h_O| / w_O).
 * The single-scattered radiance reaching the camera is
 *
 *   I(lambda) = I_s sum_c K_c(lambda) F(d.s, g_c)
 *                 integral_{t0}^{t1} rho_c(x) exp(-tau(x, x_sun) - tau(x(t0), x)) dt
 *             + [ray ends on the planet at z] (I_e + (a / pi) I_s cos(theta_s) exp(-tau(z, z_sun)))
 *                                            exp(-tau(x(t0), z)),
 *
 * with optical depth tau(A, B) = integral_A^B beta_R(lambda) rho_R + beta_M^ext rho_M + beta_O rho_O ds,
 * beta_R = 4 pi K_R / lambda^4, beta_M^ext = 4 pi (K_M + K_MA) s(lambda), beta_O = 4 pi K_O (RGB),
 * scattering constants K_R(lambda) = K_R / lambda^4, K_M(lambda) = K_M s(lambda), where
 * s(lambda) = (lambda / 0.55 um)^-alpha is the aerosol's Angstrom factor (alpha =
 * angstrom_exponent; 1 for the grey aerosol of alpha = 0), the phases F(mu, g_R = 0) and the
 * Mie phase F_M(mu) = (1 - w) F(mu, g) + w F(mu, g2) (w = g2_weight; F(mu, g) for w = 0), a
 * the ground's albedo, theta_s the sun's zenith angle at z, and x_sun the point where the
 * sun ray from x leaves the atmosphere. A point whose sun ray hits the planet is in its
 * shadow: it receives no sunlight.
 *
 * Units are the schema's: lengths in km (or any unit, as long as radii, scale heights and
 * K_R, K_M agree), wavelengths in micrometres.
 *
 * Three things differ from the Python text, not in value:
 *
 *  - JAX evaluates some sums as arrays (sums over axes, einsum); here they are loops with
 *    running sums. Sums of the same terms in another order differ by a few float32 ulps,
 *    which is all the tests allow for.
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
 * x^-4 = 1 / (x^2)^2 agree with XLA's pow to an ulp or two. The one real exponent, the
 * Angstrom factor's, has no such form: it is pow(), evaluated once per ray (see "The medium").
 *
 * Loops: the step counts are run-time values (uniforms), but WebGL2 and some drivers want
 * loops bounded by compile-time constants, so every loop runs to MAX_VIEW_STEPS or
 * MAX_SUN_STEPS and breaks at the requested count. atmos/_glsl/ defines them (512 and
 * 256) before this file; atmos refuses larger step counts for the GLSL backend. The table
 * sizes are compile-time constants too, generated from atmos._integrator.DEFAULT_TABLE_SIZES.
 */

#ifndef MAX_VIEW_STEPS
#define MAX_VIEW_STEPS 512
#endif
#ifndef MAX_SUN_STEPS
#define MAX_SUN_STEPS 256
#endif
#ifndef MAX_GAUSS_SUN_STEPS
#define MAX_GAUSS_SUN_STEPS 64
#endif
// Table sizes and direction rules of scattering = "multiple" (atmos._integrator.TableSizes;
// atmos/_glsl/ generates these from DEFAULT_TABLE_SIZES, the values below are the same).
#ifndef TRANSMITTANCE_WIDTH
#define TRANSMITTANCE_WIDTH 32
#define TRANSMITTANCE_HEIGHT 64
#define TRANSMITTANCE_NODES 12
#define MULTIPLE_WIDTH 32
#define MULTIPLE_HEIGHT 32
#define MULTIPLE_MOMENTS 6
#define MIE_PHASE_NODES 128
#define IRRADIANCE_SIZE 32
#define MS_GROUND_DIRECTIONS 4
#define MS_SKY_DIRECTIONS 6
#define MS_AZIMUTHS 4
#define MS_STEPS 12
#define MS_AZIMUTH_STEP 0.7853982
#define MS_AZIMUTH_WEIGHT 1.5707964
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
 * The Mie phase of the medium (_integrator._density.Medium.mie_phase): one Cornette-Shanks
 * lobe F(mu, g), or with a second lobe of weight w = g2_weight and asymmetry g2
 *
 *   F_M(mu) = (1 - w) F(mu, g) + w F(mu, g2),
 *
 * a mixture of two normalised phases, so again of integral 4 pi: a forward peak (g > 0) with
 * a broad or backward lobe (g2 <= 0) beside it, which one lobe cannot make. Python leaves the
 * second lobe out of the program for an atmosphere known to have w = 0 (Physics.two_lobes);
 * here the uniform's value chooses, so that w = 0 gives F(mu, g) exactly, as before the lobe
 * existed. (The mixture itself would too in IEEE arithmetic, (1 - 0) F + 0 F2 = F, but a
 * compiler may contract it into other roundings.) ATMOS_TWO_LOBES 0 (atmos._gl and the viewer
 * define it for w = 0, as ATMOS_OZONE: integrals.glsl) leaves the second lobe out of the program,
 * which a CPU rasteriser would otherwise evaluate in every pixel of the tables mode's lookup.
 */
#ifndef ATMOS_TWO_LOBES
#define ATMOS_TWO_LOBES 1
#endif

float mie_phase(AtmosphereParameters atmosphere, float mu) {
#if ATMOS_TWO_LOBES
  float w = atmosphere.g2_weight;
  if (w == 0.0) return phase_function(mu, atmosphere.g);
  return (1.0 - w) * phase_function(mu, atmosphere.g) + w * phase_function(mu, atmosphere.g2);
#else
  return phase_function(mu, atmosphere.g);
#endif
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

// The ozone layer's tent profile (_integrator._density._ozone_density): 0 at h_O -/+ w_O,
// 1 at the peak, rho_O = max(0, 1 - |h - h_O| / w_O) (Bruneton 2017's two linear layers).
float ozone_density(float h, float ozone_height, float ozone_half_width) {
  return max(1.0 - abs(h - ozone_height) / ozone_half_width, 0.0);
}

/*
 * The medium (_integrator._density.Medium)
 * ----------------------------------------
 *
 * The constants that multiply the density lengths, computed once per ray (per texel in the
 * table passes): per-channel Rayleigh scattering, also its extinction,
 * beta_R = 4 pi K_R / lambda^4; Mie scattering beta_M = 4 pi K_M(lambda) and extinction
 * 4 pi (K_M + K_MA) s(lambda); ozone absorption beta_O = 4 pi K_O (RGB). The components of
 * every density length are (Rayleigh, Mie, ozone), as a vec3: here the ozone layer is always
 * integrated (Python skips it, statically, for an atmosphere known to have K_MA = K_O = 0;
 * with those zero the extra terms add exact zeros, and the values agree).
 *
 * The aerosol (Medium.aerosol_spectrum, Medium.K_M, beta_M_extinction). Angstrom's law makes
 * its scattering and its absorption alike a power of the wavelength, K and K_MA being their
 * values at the reference wavelength lambda_0 = MIE_REFERENCE_WAVELENGTH (0.55 um):
 *
 *   K_M(lambda) = K_M s(lambda),   K_MA(lambda) = K_MA s(lambda),   s(lambda) = (lambda / lambda_0)^-alpha,
 *
 * so that the single-scattering albedo K_M / (K_M + K_MA) is the same in every channel. alpha = 0
 * is a grey aerosol (s = 1: O'Neil's Mie); alpha ~ 1.3 is Angstrom's continental haze, 4 would
 * be particles small enough to scatter as air does. The factor is per channel, as the
 * wavelengths are, and formed in Python's order: (lambda / lambda_0) rounded, then its power,
 * then K_M s and (K_M + K_MA) s. Python does not compute s at all for an atmosphere known to
 * have alpha = 0 (Physics.spectral_aerosol); here the uniform's value chooses s = 1 exactly, so
 * that K_M s = K_M and the grey aerosol's render is bit for bit what it was before alpha existed,
 * and ATMOS_SPECTRAL_AEROSOL 0 (atmos._gl and the viewer define it for alpha = 0, as they define
 * ATMOS_OZONE: integrals.glsl) leaves the power out of the program: a CPU rasteriser runs both
 * sides of the uniform branch, and medium_from runs in every pixel of the tables mode's lookup.
 * Otherwise s is GLSL's pow() (exp2(-alpha log2(x)), a few float32 ulps from XLA's pow: the
 * exponent is at most 4 |log2(x)| ~ 2.6 for visible light, so the rounding of its product
 * costs little; once per ray).
 */
#ifndef MIE_REFERENCE_WAVELENGTH
#define MIE_REFERENCE_WAVELENGTH 0.55
#endif

#ifndef ATMOS_SPECTRAL_AEROSOL
#define ATMOS_SPECTRAL_AEROSOL 1
#endif

vec3 aerosol_spectrum(AtmosphereParameters atmosphere) {
#if ATMOS_SPECTRAL_AEROSOL
  if (atmosphere.angstrom_exponent == 0.0) return vec3(1.0);
  return pow(atmosphere.wavelengths / MIE_REFERENCE_WAVELENGTH, vec3(-atmosphere.angstrom_exponent));
#else
  return vec3(1.0);
#endif
}

struct Medium {
  float R_p;
  float R_a;
  float H_R;
  float H_M;
  float ozone_height;
  float ozone_half_width;
  vec3 K_R;  // K_R(lambda) = K_R / lambda^4, the Rayleigh scattering constant per channel
  vec3 K_M;  // K_M(lambda) = K_M s(lambda), the Mie scattering constant per channel
  vec3 beta_R;
  vec3 beta_M;
  vec3 beta_M_extinction;
  vec3 beta_O;
};

Medium medium_from(AtmosphereParameters atmosphere) {
  Medium m;
  m.R_p = atmosphere.planet_radius;
  m.R_a = atmosphere.atmosphere_radius;
  m.H_R = atmosphere.H_R;
  m.H_M = atmosphere.H_M;
  m.ozone_height = atmosphere.ozone_height;
  m.ozone_half_width = atmosphere.ozone_half_width;
  vec3 lambda2 = atmosphere.wavelengths * atmosphere.wavelengths;
  m.K_R = atmosphere.K_R * (1.0 / (lambda2 * lambda2));
  m.beta_R = FOUR_PI * m.K_R;
  vec3 s = aerosol_spectrum(atmosphere);
  m.K_M = atmosphere.K_M * s;
  m.beta_M = FOUR_PI * m.K_M;
  m.beta_M_extinction = FOUR_PI * ((atmosphere.K_M + atmosphere.K_MA) * s);
  m.beta_O = FOUR_PI * atmosphere.K_O;
  return m;
}

// Rayleigh, Mie and ozone densities at height h >= 0 (Medium.densities).
vec3 densities(Medium m, float h) {
  return vec3(exp(-h / m.H_R), exp(-h / m.H_M), ozone_density(h, m.ozone_height, m.ozone_half_width));
}

// Per-channel optical depth of (Rayleigh, Mie, ozone) density lengths (Medium.optical_depth),
// summed in Python's order.
vec3 optical_depth(Medium m, vec3 depths) {
  return m.beta_R * depths.x + m.beta_M_extinction * depths.y + m.beta_O * depths.z;
}

// Per-channel scattering coefficient sigma_s = beta_R rho_R + beta_M rho_M (Medium.scattering).
vec3 scattering_coefficient(Medium m, float rho_R, float rho_M) {
  return m.beta_R * rho_R + m.beta_M * rho_M;
}

/*
 * The planet's shadow, per sample (_integrator._geometry._sunlit): the sun ray x + u s meets
 * the planet ahead (u > 0) exactly when it heads down, x.s < 0, and passes within R_p of the
 * centre, (x.s)^2 > |x|^2 - R_p^2 = q.
 */
bool sunlit(float q, float b_sun) {
  return !(b_sun < 0.0 && b_sun * b_sun > q);
}

/*
 * The view segment (_integrator._ray._ray_setup)
 * ----------------------------------------------
 *
 * [t_near, t_near + L] along o + t d. The ray meets the atmosphere if the line crosses
 * its sphere and the far crossing is ahead of the origin (the return value). The camera is
 * outside the planet, so both planet roots have one sign: t_ground > 0 means the planet is
 * ahead, and the segment then ends on it (hit_planet). A segment starts at the origin if the
 * camera is inside the atmosphere (t_in < 0).
 *
 * Samples are placed relative to the segment start x_0 = o + t_near d rather than to the
 * camera, and carry q = |x|^2 - R_p^2 rather than |x|^2, so that heights are accurate to
 * float32 rounding of the height, not of the radius. A sample at t from x_0 needs no vector
 * arithmetic: q(t) = q_0 + t (2 x_0.d + t), and x(t).s = x_0.s + t d.s, the b of its sun ray.
 */
struct RayGeometry {
  float b0;      // x_0.d
  float q0;      // |x_0|^2 - R_p^2
  float b_sun0;  // x_0.s
  float mu;      // d.s
  float L;       // the segment's length [km]
  bool hit_planet;
};

bool ray_setup(float R_p, float R_a, vec3 origin, vec3 direction, vec3 sun, out RayGeometry g) {
  float b = dot3(origin, direction);
  float t_in, t_out;
  bool hit_atmosphere = ray_sphere(b, norm2_minus_square(origin, R_a), t_in, t_out);
  hit_atmosphere = hit_atmosphere && t_out > 0.0;
  float t_ground, t_ground_far;
  float c_planet = norm2_minus_square(origin, R_p);
  bool hit_planet = ray_sphere(b, c_planet, t_ground, t_ground_far);
  // A camera on the surface in float32 (c_planet <= 0) looking down sees the ground at t = 0:
  // an empty segment, the surface term only.
  bool on_surface = c_planet <= 0.0 && b < 0.0;
  g.hit_planet = hit_atmosphere && ((hit_planet && t_ground > 0.0) || on_surface);
  if (on_surface) t_ground = 0.0;
  float t_near = max(t_in, 0.0);
  float t_end = g.hit_planet ? t_ground : t_out;
  g.L = t_end - t_near;
  vec3 x0 = origin + t_near * direction;
  g.b0 = dot3(x0, direction);
  g.q0 = norm2_minus_square(x0, R_p);
  g.mu = dot3(direction, sun);
  g.b_sun0 = dot3(x0, sun);
  return hit_atmosphere;
}
