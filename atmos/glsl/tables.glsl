/**
 * atmos/glsl/tables.glsl: the last part of the GLSL library, after atmosphere.glsl and
 * integrals.glsl (read atmosphere.glsl's header first: notation, units, and how the generator
 * assembles a shader). atmos._glsl.library_source() puts the files one after the other; this
 * one holds the tables behind scattering = "multiple" and their lookups, which use the other
 * files' geometry, densities and line integrals but are used by none of their functions.
 */

/*
 * Transmittance to the top of the atmosphere, tabulated (_integrator._transmittance)
 * ==================================================================================
 *
 * The first of the three tables behind scattering = "multiple". Along a ray that leaves the
 * atmosphere without meeting the planet, the optical depth from radius r in the direction of
 * zenith cosine mu is a function of (r, mu) alone, tabulated on Bruneton's (2017)
 * parameterisation, which puts texels where it changes fastest (near the ground and the
 * horizon): with H = sqrt(R_a^2 - R_p^2), rho = sqrt(r^2 - R_p^2) and d the distance to the
 * top of the atmosphere,
 *
 *   x_r = rho / H,   x_mu = (d - d_min) / (d_max - d_min),   d_min = R_a - r, d_max = rho + H,
 *
 * both sampled at i / (n - 1). Texel (i, j) of a TRANSMITTANCE_WIDTH x TRANSMITTANCE_HEIGHT
 * RGBA32F texture (i the radius, j the zenith cosine) holds the RGB optical depth, the line
 * integrals of the gauss quadrature with TRANSMITTANCE_NODES nodes (transmittance_table).
 * The ray a texel stands for (_texel_ray): (q, b) = (r^2 - R_p^2, r mu), mu from the law of
 * cosines R_a^2 = r^2 + d^2 + 2 r d mu (straight up where d = 0).
 */
vec3 transmittance_texel(AtmosphereParameters atmosphere, ivec2 texel) {
  Medium m = medium_from(atmosphere);
  float x_r = float(texel.x) * (1.0 / float(TRANSMITTANCE_WIDTH - 1));
  float x_mu = float(texel.y) * (1.0 / float(TRANSMITTANCE_HEIGHT - 1));
  float H2 = (m.R_a - m.R_p) * (m.R_a + m.R_p);
  float H = sqrt(H2);
  float rho = H * x_r;
  float r = sqrt(rho * rho + m.R_p * m.R_p);
  float d_min = m.R_a - r, d_max = rho + H;
  float d = d_min + x_mu * (d_max - d_min);
  float mu = d > 0.0 ? (H2 - rho * rho - d * d) / (2.0 * r * d) : 1.0;
  set_line_nodes(TRANSMITTANCE_NODES);
  return optical_depth(m, line_depths(m, rho * rho, r * clamp(mu, -1.0, 1.0), TRANSMITTANCE_NODES));
}

/*
 * Bilinear interpolation (_transmittance.bilinear) of table[i, j] (texel (column0 + i, j) of a
 * texture whose block of size.x x size.y texels from column column0 holds the table) sampled at
 * (i / (size.x - 1), j / (size.y - 1)), at (x, y) clamped to [0, 1]. By texelFetch and
 * arithmetic rather than the hardware's filtering, whose weights have 8 bits on many GPUs: the
 * same rule and the same rounding as JAX. The multiple-scattering table keeps one block per
 * moment side by side (column0 = l MULTIPLE_WIDTH); the others are one block (column0 = 0).
 */
vec3 table_bilinear_block(sampler2D table, ivec2 size, int column0, float x, float y) {
  float fx = clamp(x, 0.0, 1.0) * float(size.x - 1);
  float fy = clamp(y, 0.0, 1.0) * float(size.y - 1);
  int i = clamp(int(floor(fx)), 0, size.x - 2);
  int j = clamp(int(floor(fy)), 0, size.y - 2);
  float ax = fx - float(i), ay = fy - float(j);
  int c = column0 + i;
  vec3 top = texelFetch(table, ivec2(c, j), 0).rgb * (1.0 - ay) + texelFetch(table, ivec2(c, j + 1), 0).rgb * ay;
  vec3 bottom = texelFetch(table, ivec2(c + 1, j), 0).rgb * (1.0 - ay) + texelFetch(table, ivec2(c + 1, j + 1), 0).rgb * ay;
  return top * (1.0 - ax) + bottom * ax;
}

vec3 table_bilinear(sampler2D table, ivec2 size, float x, float y) {
  return table_bilinear_block(table, size, 0, x, y);
}

// Optical depth to the top of the atmosphere from a point (q = r^2 - R_p^2) along a ray with
// b = x.u that does not meet the planet, from the table (optical_depth_lookup).
vec3 optical_depth_lookup(sampler2D transmittance_table, Medium m, float q, float b) {
  float H2 = (m.R_a - m.R_p) * (m.R_a + m.R_p);
  float H = sqrt(H2);
  float rho = sqrt(max(q, 0.0));
  float r = sqrt(m.R_p * m.R_p + max(q, 0.0));
  float d_near_unused, d;
  ray_sphere(b, q - H2, d_near_unused, d);
  float d_min = m.R_a - r, d_max = rho + H;
  float span = d_max - d_min;
  float x_mu = span > 0.0 ? (d - d_min) / span : 0.0;
  return table_bilinear(transmittance_table, ivec2(TRANSMITTANCE_WIDTH, TRANSMITTANCE_HEIGHT), rho / H, x_mu);
}

/*
 * Every order of scattering above the first (_integrator._multiple)
 * ================================================================
 *
 * After Hillaire (2020), extended with directional moments. At a point x at height h with the
 * sun at zenith cosine mu_s, the light of second order arriving from a direction omega is the
 * single scattering along the ray from x to the ground or the top of the atmosphere, with the
 * true phase functions, plus the sunlit ground where the ray ends on it (at z; per unit sun
 * irradiance, T_sun the transmittance to the sun, 0 in the planet's shadow):
 *
 *   L_1(x, omega) = int_0^t1 T(x, y) sum_c sigma_c(y) p_c(omega.s) T_sun(y) dt
 *                   + T(x, z) (a / pi) max(n_z.s, 0) T_sun(z).
 *
 * The table keeps its moments on the six real spherical harmonics of degree <= 2 that are even
 * about the plane of the zenith and the sun (HARMONICS; harmonic() below),
 * L_lm = oint L_1 Y_lm domega, so that by Funk-Hecke the light scattered towards a direction
 * omega is J(omega) = sum_c sigma_c sum_lm lambda_l^c L_lm Y_lm(omega), with
 * lambda_l = 2 pi int p(t) P_l(t) dt (Rayleigh 1, 0, 1/10; Mie's from its own pass,
 * mie_moments_texel). Higher orders follow Hillaire's series: with
 * f_ms(x) = oint (1 / 4 pi) [int_0^t1 T sigma_s dt + T(x, z) a] domega the fraction of uniform
 * isotropic light at x that comes back to it after one more scattering (in the air or on the
 * ground), Psi_lm = L_lm / (1 - f_ms).
 *
 * Psi_lm is tabulated on x_h = sqrt(h / (R_a - R_p)) (rows denser near the ground, where Mie
 * air lives) x x_mu = sqrt((mu_s - mu_min) / (1 - mu_min)) (columns denser about the
 * terminator; below mu_min = -2 sqrt(1 - (R_p / R_a)^2) all air in sight is in the planet's
 * shadow): the JAX table's [i, j, l] is texel (l MULTIPLE_WIDTH + i, j) of a
 * (MULTIPLE_MOMENTS MULTIPLE_WIDTH) x MULTIPLE_HEIGHT texture, six blocks side by side, one
 * fragment per moment (the six fragments of a point march the same rays: a single RGBA target
 * cannot hold 18 numbers, and WebGL2 promises only four colour attachments). Directions are a
 * product rule: Gauss-Legendre in the zenith cosine split at the local horizon
 * (MS_GROUND_DIRECTIONS below it, MS_SKY_DIRECTIONS above) x MS_AZIMUTHS equal azimuths over a
 * half turn (the field is mirror-symmetric about the plane of the zenith and the sun). Along
 * each direction MS_STEPS midpoint cells in u, t = t_1 u^2, crowd the samples near x, where the
 * transmittance falls; the sun transmittance comes from the transmittance table.
 *
 * The sky's irradiance of the ground, E(mu_s) = int_{mu > 0} L_sky mu domega at h = 0
 * (texel j of an IRRADIANCE_SIZE x 1 texture, on the same x_mu), integrates single scattering
 * with the true phase functions plus J over the upper hemisphere.
 */

// Transmittance to the sun from a point (q, b_sun = x.s): the table's, 0 in the planet's
// shadow (_sun_transmittance).
vec3 table_sun_transmittance(sampler2D transmittance_table, Medium m, float q, float b_sun) {
  return sunlit(q, b_sun) ? exp(-optical_depth_lookup(transmittance_table, m, q, b_sun)) : vec3(0.0);
}

/*
 * The product rule's zenith cosines and solid-angle weights at a point (_direction_rule):
 * direction k < MS_GROUND_DIRECTIONS lies below the horizon cosine
 * mu_h = -sqrt(1 - (R_p / r)^2) = -sqrt(q) / r, the rest above it; each weight carries the
 * azimuths' 2 x pi / MS_AZIMUTHS (both halves of the turn).
 */
void direction_node(float q, float r, int k, out float mu, out float weight) {
  float mu_horizon = -sqrt(max(q, 0.0)) / r;
  bool ground = k < MS_GROUND_DIRECTIONS;
  float lo = ground ? -1.0 : mu_horizon, hi = ground ? mu_horizon : 1.0;
  float node;
  gauss_legendre_node(ground ? MS_GROUND_DIRECTIONS : MS_SKY_DIRECTIONS, ground ? k : k - MS_GROUND_DIRECTIONS,
                      node, weight);
  float half_width = 0.5 * (hi - lo);
  mu = lo + half_width * (1.0 + node);
  weight = half_width * weight * MS_AZIMUTH_WEIGHT;
}

/*
 * The march along one direction (_march): from a point (q, r) with zenith cosine mu to the
 * ground or the top of the atmosphere, t_end, in MS_STEPS midpoint cells of u, t = t_end u^2,
 * dt = 2 t_end u / MS_STEPS. At each sample: the densities, sigma_t and sigma_s, x.s, and the
 * transmittance from the point, exp(-(tau + sigma_t dt / 2)) with tau the running sum. The
 * two integrands (Psi's and the irradiance's) differ, so the march is written out in each
 * texel function; this one returns the geometry they share.
 */
float march_length(Medium m, float q, float r, float mu, out bool hit_ground) {
  float b = r * mu;
  float t_ground, t_far_unused, t_near_unused, t_top;
  // Both roots are ahead when the line meets the planet heading down; from a point on the
  // surface (q = 0) the near one is 0: the ground is right there.
  hit_ground = ray_sphere(b, q, t_ground, t_far_unused);
  hit_ground = hit_ground && b < 0.0;
  t_ground = max(t_ground, 0.0);
  ray_sphere(b, q - (m.R_a - m.R_p) * (m.R_a + m.R_p), t_near_unused, t_top);
  return max(hit_ground ? t_ground : t_top, 0.0);
}

/*
 * The tables' sun coordinate (_lowest_sun, _sun_coordinate, _table_suns). The smallest sun
 * zenith cosine is twice the depression of the horizon seen from the top of the atmosphere,
 * mu_min = -2 sqrt(1 - (R_p / R_a)^2) (-0.27 for Earth), at least -1: with the sun lower still,
 * all the air within sight of a point is in the planet's shadow. x_mu = sqrt((mu_s - mu_min) /
 * (1 - mu_min)) crowds the texels about the terminator, where the light of higher orders falls
 * from day to night; column j of n stands for mu_s = mu_min + (1 - mu_min) (j / (n - 1))^2.
 */
float lowest_sun(Medium m) {
  return max(-2.0 * sqrt((m.R_a - m.R_p) * (m.R_a + m.R_p)) / m.R_a, -1.0);
}

float sun_coordinate(Medium m, float mu_s) {
  float lowest = lowest_sun(m);
  return sqrt(max((mu_s - lowest) / (1.0 - lowest), 0.0));
}

float table_sun(Medium m, int j, int n) {
  float lowest = lowest_sun(m);
  float x = float(j) * (1.0 / float(n - 1));
  return lowest + (1.0 - lowest) * (x * x);
}

/*
 * The six real spherical harmonics kept (HARMONICS, harmonics(z, x)), of a unit direction with
 * up-component z and component x towards the sun's azimuth (x^2 + y^2 = 1 - z^2), in the
 * order (l, m) = (0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2): 1 / sqrt(4 pi),
 * sqrt(3 / 4 pi) z, sqrt(3 / 4 pi) x, sqrt(5 / 16 pi) (3 z^2 - 1), sqrt(15 / 4 pi) x z,
 * sqrt(15 / 16 pi) (x^2 - y^2) (the constants as Python's float64 values, rounded once).
 */
float harmonic(int l, float z, float x) {
  if (l == 0) return 0.28209479177387814;
  if (l == 1) return 0.4886025119029199 * z;
  if (l == 2) return 0.4886025119029199 * x;
  if (l == 3) return 0.31539156525252005 * (3.0 * z * z - 1.0);
  if (l == 4) return 1.0925484305920792 * x * z;
  return 0.5462742152960396 * (2.0 * x * x - (1.0 - z * z));
}

// The degree l of harmonic k (the band of Funk-Hecke's lambda_l): 0, 1, 1, 2, 2, 2.
int harmonic_degree(int k) {
  return k == 0 ? 0 : (k < 3 ? 1 : 2);
}

/*
 * The mean transmittance over a cell of length dt whose extinction sigma_t is constant, entered
 * at optical depth tau: exp(-tau) (1 - exp(-x)) / x, x = sigma_t dt (cell_transmittance in
 * atmos/_integrator/_multiple.py). A source constant over the cell then integrates exactly
 * however thick the cell is, where the midpoint value exp(-tau - x/2) undercounts it by
 * sinh(x/2)/(x/2) (2.4x at x = 5: near-horizontal directions in a low, thick haze). Below
 * x = 0.02 a cubic series replaces the quotient, whose float32 rounding it beats there.
 */
vec3 cell_transmittance(vec3 tau, vec3 sigma_t, float dt) {
  vec3 x = sigma_t * dt;
  vec3 series = 1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0));
  vec3 quotient = (1.0 - exp(-x)) / max(x, vec3(0.02));
  return exp(-tau) * mix(quotient, series, lessThan(x, vec3(0.02)));
}

/*
 * lambda_l = 2 pi int_{-1}^{1} p_M(t) P_l(t) dt, l = 0, 1, 2, of the Mie phase (mie_moments),
 * p_M = F_M / 4 pi with F_M the medium's phase (mie_phase: one lobe or two), by
 * MIE_PHASE_NODES-node Gauss-Legendre in the cosine: the one texel (rgb = lambda_0..2) of its
 * own pass, so that it follows g, g2 and g2_weight live like the tables (128 phase evaluations
 * per pixel would cost the main shader more than its march). lambda_0 = 1 (p_M is normalised)
 * and lambda_1 is the mean scattering cosine. The moments are linear in the phase, so with two
 * lobes lambda_l = (1 - w) lambda_l(g) + w lambda_l(g2); they are summed here as Python sums them,
 * node by node on the mixture's value. The nodes and weights are constant arrays
 * that atmos/_glsl.py generates into this pass only (numpy's, rounded to float32, as JAX's):
 * Newton's method for 128 nodes (gauss_legendre_node) would run ~1e5 loop iterations, and
 * llvmpipe silently ends a loop after 65 535.
 */
#ifdef ATMOS_MIE_PHASE_RULE
vec3 mie_moments_texel(AtmosphereParameters atmosphere, ivec2 texel) {
  vec3 total = vec3(0.0);
  for (int k = 0; k < MIE_PHASE_NODES; ++k) {
    float t = MIE_PHASE_COSINES[k], w = MIE_PHASE_WEIGHTS[k];
    float p = mie_phase(atmosphere, t) / FOUR_PI;
    total += vec3(1.0, t, 0.5 * (3.0 * t * t - 1.0)) * (w * p);
  }
  return 2.0 * PI * total;
}
#endif

// Psi_lm at table texel (l MULTIPLE_WIDTH + i, j): h = (R_a - R_p) x_h^2, mu_s = table_sun(j)
// (_multiple_texel): moment l of the second order's incoming light, over 1 - f_ms.
vec3 multiple_texel(AtmosphereParameters atmosphere, sampler2D transmittance_table, ivec2 texel) {
  Medium m = medium_from(atmosphere);
  int l = texel.x / MULTIPLE_WIDTH;
  float x_h = float(texel.x - l * MULTIPLE_WIDTH) * (1.0 / float(MULTIPLE_WIDTH - 1));
  float h = (m.R_a - m.R_p) * (x_h * x_h);
  float mu_s = table_sun(m, texel.y, MULTIPLE_HEIGHT);
  float r = m.R_p + h;
  float q = h * (2.0 * m.R_p + h);
  float sin_s = sqrt(max(1.0 - mu_s * mu_s, 0.0));
  float b_sun0 = r * mu_s;
  const float P_U = 0.07957747154594767;  // 1 / (4 pi)
  vec3 moment = vec3(0.0), f_sum = vec3(0.0);
  for (int k = 0; k < MS_GROUND_DIRECTIONS + MS_SKY_DIRECTIONS; ++k) {
    float mu, weight;
    direction_node(q, r, k, mu, weight);
    float b = r * mu;
    bool hit_ground;
    float t_end = march_length(m, q, r, mu, hit_ground);
    for (int a = 0; a < MS_AZIMUTHS; ++a) {
      float phi = (float(a) + 0.5) * MS_AZIMUTH_STEP;
      float x = sqrt(max(1.0 - mu * mu, 0.0)) * cos(phi);
      float cos_sun_direction = sin_s * x + mu_s * mu;  // omega.s
      float nu = clamp(cos_sun_direction, -1.0, 1.0);
      float F_R = phase_function(nu, 0.0) / FOUR_PI, F_M = mie_phase(atmosphere, nu) / FOUR_PI;
      vec3 tau = vec3(0.0), second = vec3(0.0), f = vec3(0.0);
      for (int s = 0; s < MS_STEPS; ++s) {
        float u = (float(s) + 0.5) / float(MS_STEPS);
        float t = t_end * u * u, dt = t_end * 2.0 * u / float(MS_STEPS);
        float q_t = q + t * (2.0 * b + t);
        vec3 rho = densities(m, sample_height(q_t, m.R_p));
        vec3 sigma_t = optical_depth(m, rho);
        vec3 sigma_s = scattering_coefficient(m, rho.x, rho.y);
        float b_sun = b_sun0 + t * cos_sun_direction;
        vec3 transmittance = cell_transmittance(tau, sigma_t, dt);
        tau += dt * sigma_t;
        vec3 sun = table_sun_transmittance(transmittance_table, m, q_t, b_sun);
        vec3 first = (m.beta_R * rho.x * F_R + m.beta_M * rho.y * F_M) * sun;
        second += transmittance * first * dt;
        f += transmittance * sigma_s * dt;
      }
      // The ground's reflection of the sun, for a direction that ends on it; and, in f_ms, the
      // ground's share of uniform isotropic light scattered back (irradiance pi, radiance a).
      float b_sun_ground = b_sun0 + t_end * cos_sun_direction;
      float cos_ground = clamp(b_sun_ground / m.R_p, 0.0, 1.0);
      vec3 ground = atmosphere.surface_albedo / PI * cos_ground
                    * table_sun_transmittance(transmittance_table, m, 0.0, b_sun_ground);
      if (hit_ground) {
        second += exp(-tau) * ground;
        f += exp(-tau) * atmosphere.surface_albedo;
      }
      moment += weight * (harmonic(l, mu, x) * second);
      f_sum += weight * f;
    }
  }
  // f_ms < 1 (scattering never exceeds extinction); the floor keeps an opaque, non-absorbing
  // atmosphere finite, where the series itself diverges.
  return moment / max(1.0 - P_U * f_sum, vec3(1e-3));
}

/*
 * The in-scattered light of orders >= 2 (multiple_source), per unit sun irradiance, at height h
 * with densities rho, towards a view direction with zenith cosine mu_view and cosine nu to the
 * sun, the sun at zenith cosine mu_s: J = sum_c sigma_c sum_lm lambda_l^c Psi_lm Y_lm, with
 * Psi_lm interpolated in the table and the direction's x = sin(theta) cos(phi) towards the
 * sun's azimuth from nu = mu_v mu_s + sin(theta_v) sin(theta_s) cos(phi) (0 with the sun at the
 * zenith, clamped to [-1, 1]). Truncated expansions can dip below zero: J is clipped at 0.
 */
vec3 multiple_source(sampler2D multiple_table, vec3 mie_moments, Medium m, vec3 rho, float h, float mu_view,
                     float mu_s, float nu) {
  float x_h = sqrt(max(h / (m.R_a - m.R_p), 0.0));
  float x_mu = sun_coordinate(m, mu_s);
  float sin_s = sqrt(max(1.0 - mu_s * mu_s, 0.0));
  float x = sin_s != 0.0 ? mad(-mu_view, mu_s, nu) / sin_s : 0.0;
  x = clamp(x, -1.0, 1.0);
  const vec3 RAYLEIGH_MOMENTS = vec3(1.0, 0.0, 0.1);
  vec3 rayleigh = vec3(0.0), mie = vec3(0.0);
  for (int k = 0; k < MULTIPLE_MOMENTS; ++k) {
    vec3 psi = table_bilinear_block(multiple_table, ivec2(MULTIPLE_WIDTH, MULTIPLE_HEIGHT), k * MULTIPLE_WIDTH, x_h,
                                    x_mu);
    float basis = harmonic(k, mu_view, x);
    int band = harmonic_degree(k);
    rayleigh += (RAYLEIGH_MOMENTS[band] * basis) * psi;
    mie += (mie_moments[band] * basis) * psi;
  }
  return max(m.beta_R * rho.x * rayleigh + m.beta_M * rho.y * mie, vec3(0.0));
}

// The sky's irradiance of the ground with the sun at mu_s = table_sun(j) (_irradiance_texel):
// MS_SKY_DIRECTIONS Gauss-Legendre zenith cosines on (0, 1) x the azimuths.
vec3 irradiance_texel(AtmosphereParameters atmosphere, sampler2D transmittance_table, sampler2D multiple_table,
                      sampler2D mie_moments_table, ivec2 texel) {
  Medium m = medium_from(atmosphere);
  vec3 mie_moments = texelFetch(mie_moments_table, ivec2(0, 0), 0).rgb;
  float mu_s = table_sun(m, texel.x, IRRADIANCE_SIZE);
  float q = 0.0, r = m.R_p;
  float sin_s = sqrt(max(1.0 - mu_s * mu_s, 0.0));
  float b_sun0 = r * mu_s;
  vec3 total = vec3(0.0);
  for (int k = 0; k < MS_SKY_DIRECTIONS; ++k) {
    float node, weight;
    gauss_legendre_node(MS_SKY_DIRECTIONS, k, node, weight);
    float mu = 0.5 * (1.0 + node);
    weight = 0.5 * weight * MS_AZIMUTH_WEIGHT;
    float b = r * mu;
    bool hit_ground;
    float t_end = march_length(m, q, r, mu, hit_ground);
    for (int a = 0; a < MS_AZIMUTHS; ++a) {
      float phi = (float(a) + 0.5) * MS_AZIMUTH_STEP;
      float cos_sun_direction = sin_s * sqrt(max(1.0 - mu * mu, 0.0)) * cos(phi) + mu_s * mu;
      float nu = clamp(cos_sun_direction, -1.0, 1.0);
      float F_R = phase_function(nu, 0.0) / FOUR_PI, F_M = mie_phase(atmosphere, nu) / FOUR_PI;
      vec3 tau = vec3(0.0), radiance = vec3(0.0);
      for (int s = 0; s < MS_STEPS; ++s) {
        float u = (float(s) + 0.5) / float(MS_STEPS);
        float t = t_end * u * u, dt = t_end * 2.0 * u / float(MS_STEPS);
        float q_t = q + t * (2.0 * b + t);
        float h_t = sample_height(q_t, m.R_p);
        vec3 rho = densities(m, h_t);
        vec3 sigma_t = optical_depth(m, rho);
        float b_sun = b_sun0 + t * cos_sun_direction;
        vec3 transmittance = cell_transmittance(tau, sigma_t, dt);
        tau += dt * sigma_t;
        vec3 single = (m.beta_R * rho.x * F_R + m.beta_M * rho.y * F_M)
                      * table_sun_transmittance(transmittance_table, m, q_t, b_sun);
        float r_t = sqrt(m.R_p * m.R_p + q_t);
        float mu_t = (b + t) / r_t;  // the direction's zenith cosine at the sample
        vec3 multiple = multiple_source(multiple_table, mie_moments, m, rho, h_t, mu_t, b_sun / r_t, nu);
        radiance += transmittance * (single + multiple) * dt;
      }
      total += weight * (radiance * mu);
    }
  }
  return total;
}

/*
 * The view ray's orders above the first (multiple_scattering_view): view_steps midpoint
 * cells, each adding I_s T(o, y) J(y, d) Delta t (multiple_source, with the view direction's
 * zenith cosine x.d / r and the sun's x.s / r at the sample, and nu = d.s), and a ray that ends
 * on the ground adds the sky's light on it, T(o, z) (a / pi) I_s E(mu_s,z) (E interpolated
 * linearly in x_mu = sun_coordinate(mu_s), as bilinear(table[:, None], x_mu, 0)). Whatever the
 * quadrature, this march is the midpoint rule.
 */
vec3 multiple_scattering_view(AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun, int view_steps,
                              sampler2D multiple_table, sampler2D irradiance_table, sampler2D mie_moments_table) {
  view_steps = clamp(view_steps, 1, MAX_VIEW_STEPS);
  Medium m = medium_from(atmosphere);
  RayGeometry g;
  if (!ray_setup(m.R_p, m.R_a, origin, direction, sun, g)) return vec3(0.0);
  vec3 mie_moments = texelFetch(mie_moments_table, ivec2(0, 0), 0).rgb;
  float ds = g.L / float(view_steps);
  vec3 tau = vec3(0.0), total = vec3(0.0);
  for (int i = 0; i < MAX_VIEW_STEPS; ++i) {
    if (i >= view_steps) break;
    float t = (float(i) + 0.5) * ds;
    float q = g.q0 + t * (2.0 * g.b0 + t);
    float h = sample_height(q, m.R_p);
    vec3 rho = densities(m, h);
    vec3 sigma_t = optical_depth(m, rho);
    float r = sqrt(m.R_p * m.R_p + max(q, 0.0));
    vec3 source = multiple_source(multiple_table, mie_moments, m, rho, h, (g.b0 + t) / r, (g.b_sun0 + t * g.mu) / r,
                                  g.mu);
    vec3 transmittance = cell_transmittance(tau, sigma_t, ds);
    tau += ds * sigma_t;
    total += transmittance * source * ds;
  }
  if (g.hit_planet) {
    float q_end = g.q0 + g.L * (2.0 * g.b0 + g.L);
    float cos_sun = clamp((g.b_sun0 + g.L * g.mu) / sqrt(m.R_p * m.R_p + max(q_end, 0.0)), -1.0, 1.0);
    float x = clamp(sun_coordinate(m, cos_sun), 0.0, 1.0) * float(IRRADIANCE_SIZE - 1);
    int j = clamp(int(floor(x)), 0, IRRADIANCE_SIZE - 2);
    float a = x - float(j);
    vec3 sky = texelFetch(irradiance_table, ivec2(j, 0), 0).rgb * (1.0 - a)
               + texelFetch(irradiance_table, ivec2(j + 1, 0), 0).rgb * a;
    total += atmosphere.surface_albedo / PI * sky * exp(-tau);
  }
  return atmosphere.sun_intensity * total;
}
