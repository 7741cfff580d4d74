/**
 * atmos/glsl/integrals.glsl: the second part of the GLSL library, after atmosphere.glsl (read
 * that file's header first: notation, units, and how the generator assembles a shader).
 * atmos._glsl.library_source() puts the files one after the other; this one holds the view
 * integral by both quadratures and one ray end to end (integrate_ray), on atmosphere.glsl's
 * geometry, densities, phase functions and view segment: the twin of atmos/_integrator/'s
 * _midpoint, _gauss and _ray modules.
 */

/*
 * The "midpoint" quadrature (_integrator._midpoint)
 * =================================================
 *
 * Density lengths (Rayleigh, Mie, ozone) from a point with q = r^2 - R_p^2 to the top of the
 * atmosphere towards the sun (_sun_depths_midpoint): the sun ray x + u s leaves the
 * atmosphere at u = t_exit (the far root; >= 0 for points inside, the max guards rounding),
 * cut into sun_steps cells sampled at their midpoints. Heights come from
 * q(u) = q + u (2 x.s + u), and |x|^2 - R_a^2 = q - (R_a - R_p)(R_a + R_p). Callers only ask
 * for lit points (Python gives shadowed ones a zero-length ray: either way they add nothing).
 */
vec3 sun_depths_midpoint(Medium m, float q, float b_sun, int sun_steps) {
  float t_enter_unused, t_exit;
  ray_sphere(b_sun, q - (m.R_a - m.R_p) * (m.R_a + m.R_p), t_enter_unused, t_exit);
  float sun_length = max(t_exit, 0.0);
  vec3 sun_density = vec3(0.0);
  for (int j = 0; j < MAX_SUN_STEPS; ++j) {
    if (j >= sun_steps) break;
    float t_sun = sun_length * ((float(j) + 0.5) / float(sun_steps));
    sun_density += densities(m, sample_height(q + t_sun * (2.0 * b_sun + t_sun), m.R_p));
  }
  return (sun_length / float(sun_steps)) * sun_density;
}

/*
 * The view sums (_view_midpoint): view_steps equal cells on the segment, one sample at each
 * midpoint t_i = L (i + 1/2) / V. Returns the in-scattering sums
 * Delta sum_i rho_c,i exp(-tau_i) (c = R, M) and the whole segment's density lengths.
 */
void view_midpoint(Medium m, RayGeometry g, int view_steps, int sun_steps, out vec3 scattered_R,
                   out vec3 scattered_M, out vec3 segment_depths) {
  float ds = g.L / float(view_steps);
  // Running sums over the view samples: densities (for the view density lengths), and the
  // density-weighted attenuation of each scattering component.
  vec3 density_sum = vec3(0.0);
  vec3 scattered_sum_R = vec3(0.0);
  vec3 scattered_sum_M = vec3(0.0);
  for (int i = 0; i < MAX_VIEW_STEPS; ++i) {
    if (i >= view_steps) break;
    float t = g.L * ((float(i) + 0.5) / float(view_steps));
    float q_view = g.q0 + t * (2.0 * g.b0 + t);
    vec3 rho = densities(m, sample_height(q_view, m.R_p));

    /*
     * Density lengths from the segment start to the sample: the running midpoint sum of the
     * densities already sampled plus half of the sample's own cell,
     * Delta (sum_{j<i} rho_j + rho_i / 2), second-order accurate like the midpoint rule
     * itself, without an inner loop (Python: the running sum of Delta rho plus Delta rho / 2).
     */
    density_sum += rho;
    vec3 view_depth = ds * (density_sum - 0.5 * rho);

    // In the planet's shadow a sample adds no light; its density still counts in the view depth.
    float b_sun = g.b_sun0 + t * g.mu;
    if (!sunlit(q_view, b_sun)) continue;
    vec3 sun_depth = sun_depths_midpoint(m, q_view, b_sun, sun_steps);

    /*
     * Optical depth camera -> x_i -> sun, turned into per-channel extinction only here: the
     * loops carry three density lengths instead of nine optical depths.
     */
    vec3 attenuation = exp(-optical_depth(m, view_depth + sun_depth));
    scattered_sum_R += rho.x * attenuation;
    scattered_sum_M += rho.y * attenuation;
  }
  scattered_R = ds * scattered_sum_R;
  scattered_M = ds * scattered_sum_M;
  segment_depths = ds * density_sum;
}

/*
 * The "gauss" quadrature (_integrator._gauss)
 * ===========================================
 *
 * The same integrals with the shadow boundary found in closed form, Gauss-Legendre nodes
 * on the lit pieces of the view segment, and optical depths as line integrals in the
 * variable w where the height above the line's closest approach p is exactly H w^2 (see
 * the Python package docstring, items 1-3).
 *
 * Gauss-Legendre nodes (gauss_legendre). Python takes them from numpy (leggauss, float64)
 * and rounds them to float32. The generated shaders carry the same float32 values for rules
 * of up to GAUSS_RULE_STEPS nodes as constant arrays (atmos/_glsl.py, gauss_rule_table),
 * which makes them bit for bit JAX's and costs one array read per node instead of a Newton
 * iteration per pixel. numpy's rules are symmetric (node n-1-k is -node k, with the same
 * weight), so the arrays hold the first ceil(n/2) nodes of rule n, from index n*n/4 (the sum
 * of ceil(m/2) over the rules m < n before it).
 *
 * Beyond the arrays (gauss view sums of more nodes, or the library compiled alone) node k of
 * n is found by Newton's method on the Legendre polynomial P_n from the classical first guess
 * cos(pi (k + 3/4) / (n + 1/2)), which converges to float32 precision in a few steps; the
 * weight is 2 / ((1 - x^2) P_n'(x)^2). Nodes come in increasing order, as numpy's.
 */
void gauss_legendre_node(int n, int k, out float node, out float weight) {
#ifdef ATMOS_GAUSS_RULES
  if (n <= GAUSS_RULE_STEPS) {
    // Nodes k >= ceil(n/2), i.e. 2k >= n, are the mirror images of nodes n - 1 - k.
    bool mirrored = 2 * k >= n;
    int index = n * n / 4 + (mirrored ? n - 1 - k : k);
    node = mirrored ? -GAUSS_NODES[index] : GAUSS_NODES[index];
    weight = GAUSS_WEIGHTS[index];
    return;
  }
#endif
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

// The nodes of the line integrals (sun rays, view lines; the transmittance table's), filled
// once per ray or texel by set_line_nodes for all its line integrals.
float g_line_nodes[MAX_GAUSS_SUN_STEPS];
float g_line_weights[MAX_GAUSS_SUN_STEPS];

void set_line_nodes(int n) {
#ifdef ATMOS_LINE_STEPS
  // line_depth_gauss sums that rule unrolled (line_gauss_sum, below): nothing reads the arrays.
  if (n == ATMOS_LINE_STEPS) return;
#endif
  for (int k = 0; k < MAX_GAUSS_SUN_STEPS; ++k) {
    if (k >= n) break;
    gauss_legendre_node(n, k, g_line_nodes[k], g_line_weights[k]);
  }
}

const float Z_SCALE = 0.5;

float to_z(float w) {
  float kw = Z_SCALE * w;
  return kw / sqrt(1.0 + kw * kw);
}

// The term of node z (weight `weight`) of line_depth_gauss's sum (below).
float line_depth_term(float weight, float z, float c, float p, float p_altitude, float H) {
  float inv = inversesqrt(1.0 - z * z);  // sqrt(1 + k^2 (w - c)^2)
  float w = c + z * inv / Z_SCALE;
  float height_above_p = H * w * w;
  float r_w = p + height_above_p;
  float dt_dz = (2.0 * H * r_w) * inversesqrt(H * (p + r_w)) * (inv * inv * inv / Z_SCALE);
  return weight * exp(-max(p_altitude + height_above_p, 0.0) / H) * dt_dz;
}

/*
 * Density length with scale height H from a lit point with q = r^2 - R_p^2 to the top of
 * the atmosphere along a direction with b = x.u (_line_depth_gauss), with the first `steps`
 * line nodes. Along the line r(w) = p + H w^2 with p its closest approach to the centre;
 * the nodes are spread in z = k (w - c) / sqrt(1 + k^2 (w - c)^2), k = 1/2, about the
 * interval's densest point c.
 */
/*
 * A shader whose line integrals all have the same number of nodes (the tables mode's: its sky-view
 * pass and its directly integrated pixels) defines ATMOS_LINE_STEPS to it and carries that rule
 * unrolled, its nodes and weights as literals, in line_gauss_sum (generated by atmos._glsl). Where
 * steps is that number at compile time (the compiler folds the test once the calls are inlined) the
 * sum is line_gauss_sum's; the values are the loop's, term for term. Why: SwiftShader keeps an
 * array indexed in a loop in memory, one gather a lane per read, and the tables mode reads the line
 * nodes ~4 000 times a texel; unrolled, its sky-view pass is ~25 % cheaper.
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
#ifdef ATMOS_LINE_STEPS
  if (steps == ATMOS_LINE_STEPS) return half_width * line_gauss_sum(centre, half_width, c, p, p_altitude, H);
#endif
  float total = 0.0;
  for (int k = 0; k < MAX_GAUSS_SUN_STEPS; ++k) {
    if (k >= steps) break;
    total += line_depth_term(g_line_weights[k], centre + half_width * g_line_nodes[k], c, p, p_altitude, H);
  }
  return half_width * total;
}

/*
 * The ozone density length from a lit point (q = r^2 - R_p^2) to the top of the atmosphere
 * along a direction with b = x.u (_line_depth_ozone). In s, the distance along the line from
 * its closest approach p, r = sqrt(p^2 + s^2) is smooth, and the tent is linear in r between
 * its three spheres R_p + h_O - w_O, R_p + h_O, R_p + h_O + w_O, which the line crosses at
 * +/- s_k with s_k^2 = h_k (2 R_p + h_k) - (p^2 - R_p^2) (increasing in h_k: ordered). The
 * segment [b, s_top] is the outgoing half [max(b, 0), s_top] plus, when it starts before the
 * closest approach, the mirror image [0, -b] of the incoming half; each half is cut at the
 * s_k into four pieces, each integrated by 3-point Gauss-Legendre (exact to rounding for
 * all practical purposes).
 */
const float OZONE_X[3] = float[3](-0.7745966692414834, 0.0, 0.7745966692414834);
const float OZONE_W[3] = float[3](0.5555555555555556, 0.8888888888888888, 0.5555555555555556);

float ozone_half(Medium m, float lo, float hi, float p2_minus, vec3 crossings) {
  float cuts[5] = float[5](lo, clamp(crossings.x, lo, hi), clamp(crossings.y, lo, hi), clamp(crossings.z, lo, hi), hi);
  float total = 0.0;
  for (int piece = 0; piece < 4; ++piece) {
    float centre = 0.5 * (cuts[piece] + cuts[piece + 1]), width = 0.5 * (cuts[piece + 1] - cuts[piece]);
    for (int k = 0; k < 3; ++k) {
      float s = centre + width * OZONE_X[k];
      float h = sample_height(p2_minus + s * s, m.R_p);
      total += (OZONE_W[k] * width) * ozone_density(h, m.ozone_height, m.ozone_half_width);
    }
  }
  return total;
}

float line_depth_ozone(Medium m, float q, float b) {
  float p2_minus = q - b * b;  // p^2 - R_p^2, accurate near the ground
  float s_top = sqrt(max((m.R_a - m.R_p) * (m.R_a + m.R_p) - p2_minus, 0.0));
  vec3 heights = vec3(m.ozone_height - m.ozone_half_width, m.ozone_height, m.ozone_height + m.ozone_half_width);
  vec3 crossings = sqrt(max(heights * (2.0 * m.R_p + heights) - p2_minus, vec3(0.0)));
  float lo = min(max(b, 0.0), s_top);
  return ozone_half(m, lo, s_top, p2_minus, crossings) + ozone_half(m, 0.0, max(-b, 0.0), p2_minus, crossings);
}

/*
 * ATMOS_OZONE 0 compiles the ozone line integrals out, for an atmosphere whose K_O is 0 in every
 * channel (atmos._gl and the viewer define it from the atmosphere, as Python's Physics skips
 * absorption statically). Its ozone density lengths then multiply 0 in optical_depth, so leaving
 * them out changes no bit of the result, and they are the costliest part of a line integral on a
 * CPU rasteriser: 24 tent evaluations against 2 x the sun steps exponentials (llvmpipe's sky-view
 * pass, 128 x 128 texels, ~30 % faster; SwiftShader's ~40 %). A uniform branch would not do: both
 * run a branch's code for every pixel of a SIMD group, taken or not.
 */
#ifndef ATMOS_OZONE
#define ATMOS_OZONE 1
#endif

// Each component's density length from a lit point to the top of the atmosphere
// (line_depths in _view_gauss).
vec3 line_depths(Medium m, float q, float b, int steps) {
#if ATMOS_OZONE
  float ozone = line_depth_ozone(m, q, b);
#else
  float ozone = 0.0;
#endif
  return vec3(line_depth_gauss(q, b, m.H_R, m.R_p, m.R_a, steps), line_depth_gauss(q, b, m.H_M, m.R_p, m.R_a, steps),
              ozone);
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
 * Density lengths (Rayleigh, Mie, ozone) from t = a to t = b on the view ray, by 4-point
 * Gauss-Legendre: the gaps between neighbouring view nodes are short (_view_gauss, gap).
 */
const float GAP_X[4] = float[4](-0.8611363115940526, -0.33998104358485626, 0.33998104358485626, 0.8611363115940526);
const float GAP_W[4] = float[4](0.34785484513745385, 0.6521451548625461, 0.6521451548625461, 0.34785484513745385);

vec3 view_gap(Medium m, float a, float b, float q0, float b0) {
  vec3 total = vec3(0.0);
  for (int k = 0; k < 4; ++k) {
    float t = 0.5 * (a + b) + 0.5 * (b - a) * GAP_X[k];
    total += GAP_W[k] * densities(m, sample_height(q0 + t * (2.0 * b0 + t), m.R_p));
  }
  return 0.5 * (b - a) * total;
}

// The view sums by the gauss scheme (_view_gauss); the line nodes must hold sun_steps nodes.
void view_gauss(Medium m, RayGeometry g, int view_steps, int sun_steps, out vec3 scattered_R, out vec3 scattered_M,
                out vec3 segment_depths) {
  float L = g.L, b0 = g.b0, q0 = g.q0;
  // The view nodes, shared between the lit pieces before and after the shadow in
  // proportion to their lengths (at least one each when both exist).
  float t_a, t_b;
  shadow_interval(b0, q0, g.b_sun0, g.mu, m.R_p, L, t_a, t_b);
  float lit_before = t_a, lit_after = L - t_b;
  float total_lit = lit_before + lit_after;
  int share = int(floor(float(view_steps) * (total_lit != 0.0 ? lit_before / total_lit : 0.0) + 0.5));
  if (view_steps > 1) share = clamp(share, 1, view_steps - 1);
  int n_before = lit_after > 0.0 ? (lit_before > 0.0 ? share : 0) : view_steps;

  // Across the shadowed stretch the view density lengths come from differences of line
  // depths, towards the camera for rays that end on the ground (so the line never dips
  // below it), away from it otherwise: depth(t) = sign (D(x_0) - D(x(t))).
  float sign_line = g.hit_planet ? -1.0 : 1.0;
  float q_a = q0 + t_a * (2.0 * b0 + t_a), q_b = q0 + t_b * (2.0 * b0 + t_b);
  vec3 line_start = line_depths(m, q0, sign_line * b0, sun_steps);
  vec3 line_a = line_depths(m, q_a, sign_line * (b0 + t_a), sun_steps);
  vec3 line_b = line_depths(m, q_b, sign_line * (b0 + t_b), sun_steps);
  // Density lengths are >= 0 (a difference of two line depths may round below).
  vec3 depth_at_t_b = max(sign_line * (line_start - line_b), vec3(0.0));
  vec3 shadow = max(sign_line * (line_a - line_b), vec3(0.0));

  scattered_R = vec3(0.0);
  scattered_M = vec3(0.0);
  vec3 depth = vec3(0.0);  // density lengths from x_0 to the current node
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
    depth = (crossing ? depth_at_t_b : depth) + view_gap(m, crossing ? t_b : t_prev, t, q0, b0);
    t_prev = t;
    float q = q0 + t * (2.0 * b0 + t);
    float h = sample_height(q, m.R_p);
    float rho_R = exp(-h / m.H_R);
    float rho_M = exp(-h / m.H_M);
    float b_sun = g.b_sun0 + t * g.mu;
    if (!sunlit(q, b_sun)) continue;  // in the planet's shadow
    vec3 attenuation = exp(-optical_depth(m, depth + line_depths(m, q, b_sun, sun_steps)));
    scattered_R += (weight * rho_R) * attenuation;
    scattered_M += (weight * rho_M) * attenuation;
  }
  // The rest of the last piece, and the shadowed stretch if it runs to the end.
  depth += view_gap(m, t_prev, n_before < view_steps ? L : t_a, q0, b0);
  if (n_before >= view_steps) depth += shadow;
  segment_depths = depth;
}

/*
 * One ray end to end (_integrator._ray)
 * =====================================
 *
 * The lit ground (_ground_sun). Where the view ray ends on the planet, at z = x(L) with
 * |z| = R_p, the sun stands at zenith cosine z.s / R_p (0 at night, where z is in the
 * shadow); its light reaches z through the sun ray's optical depth, by the quadrature's own
 * sun depths (quadrature 0 midpoint, 1 gauss, whose line nodes hold sun_steps nodes).
 * Returns the cosine and sets the sun transmittance T_sun(z).
 */
float ground_sun(Medium m, RayGeometry g, int quadrature, int sun_steps, out vec3 sun_transmittance) {
  float q = g.q0 + g.L * (2.0 * g.b0 + g.L);
  float b_sun = g.b_sun0 + g.L * g.mu;  // z.s
  sun_transmittance = vec3(0.0);
  if (!g.hit_planet || !sunlit(q, b_sun)) return 0.0;
  vec3 depths = quadrature == 1 ? line_depths(m, q, b_sun, sun_steps) : sun_depths_midpoint(m, q, b_sun, sun_steps);
  sun_transmittance = exp(-optical_depth(m, depths));
  return clamp(b_sun / m.R_p, 0.0, 1.0);
}

/*
 * The radiance from the in-scattering integrals and the whole segment's density lengths
 * (_single, both quadratures): the integrals weighted by the scattering constants K_R(lambda),
 * K_M(lambda) and the phases F(mu, 0), F_M(mu) (mie_phase: one lobe or two). A ray that ends on
 * the planet adds the surface's radiance,
 * attenuated on its way to the camera, and hides whatever is behind (transmittance 0): its
 * own I_e plus the sunlight a Lambertian ground of albedo a reflects,
 * (a / pi) I_s cos(theta_s) T_sun(z).
 */
vec3 finish_ray(AtmosphereParameters atmosphere, Medium m, RayGeometry g, vec3 scattered_R, vec3 scattered_M,
                vec3 segment_depths, float cos_sun, vec3 ground_sun_transmittance, out vec3 transmittance) {
  // d.s may exceed 1 by an ulp: the phase function sees a cosine.
  float mu_phase = clamp(g.mu, -1.0, 1.0);
  vec3 in_scattered = atmosphere.sun_intensity *
      (m.K_R * phase_function(mu_phase, 0.0) * scattered_R + m.K_M * mie_phase(atmosphere, mu_phase) * scattered_M);
  vec3 view_transmittance = exp(-optical_depth(m, segment_depths));
  vec3 reflected = atmosphere.surface_albedo / PI * cos_sun * ground_sun_transmittance;  // per unit I_s
  vec3 surface = g.hit_planet ? (atmosphere.surface_color + atmosphere.sun_intensity * reflected) * view_transmittance
                              : vec3(0.0);
  transmittance = g.hit_planet ? vec3(0.0) : view_transmittance;
  return in_scattered + surface;
}

/*
 * integrate_ray
 * -------------
 *
 * Single-scattering radiance and background transmittance along one ray
 * (_integrator._ray.integrate_ray with tables=None), by the quadrature with index
 * `quadrature` in atmos.QUADRATURES (0 midpoint, 1 gauss).
 *
 *   atmosphere      the parameters (schema keys as members)
 *   origin          ray origin, outside the planet (in space or in the atmosphere)
 *   direction       unit view direction
 *   sun             unit direction towards the sun
 *   view_steps      cells (midpoint) or nodes (gauss) on the view segment, 1 to MAX_VIEW_STEPS
 *   sun_steps       cells or nodes on each sun ray, 1 to MAX_SUN_STEPS (midpoint) or
 *                   MAX_GAUSS_SUN_STEPS (gauss); clamped (Python refuses others)
 *   transmittance   (out) RGB transmittance of whatever lies behind the atmosphere along
 *                   the ray: 1 for a miss, exp(-tau) through the atmosphere, 0 where the
 *                   opaque planet is hit. Composite as radiance + transmittance * background.
 *
 * Returns the RGB radiance, in the units of sun_intensity.
 */
vec3 integrate_ray_by(int quadrature, AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun,
                      int view_steps, int sun_steps, out vec3 transmittance) {
  view_steps = clamp(view_steps, 1, MAX_VIEW_STEPS);
  sun_steps = clamp(sun_steps, 1, quadrature == 1 ? MAX_GAUSS_SUN_STEPS : MAX_SUN_STEPS);
  Medium m = medium_from(atmosphere);
  // A miss: Python integrates an empty segment, whose sums all vanish: no light, and the
  // background is seen unattenuated.
  RayGeometry g;
  if (!ray_setup(m.R_p, m.R_a, origin, direction, sun, g)) {
    transmittance = vec3(1.0);
    return vec3(0.0);
  }
  vec3 scattered_R, scattered_M, segment_depths;
  if (quadrature == 1) {
    set_line_nodes(sun_steps);
    view_gauss(m, g, view_steps, sun_steps, scattered_R, scattered_M, segment_depths);
  } else {
    view_midpoint(m, g, view_steps, sun_steps, scattered_R, scattered_M, segment_depths);
  }
  vec3 ground_sun_transmittance;
  float cos_sun = ground_sun(m, g, quadrature, sun_steps, ground_sun_transmittance);
  return finish_ray(atmosphere, m, g, scattered_R, scattered_M, segment_depths, cos_sun, ground_sun_transmittance,
                    transmittance);
}

// The midpoint scheme (the reference; Shadertoy's), and the gauss scheme.
vec3 integrate_ray(AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun,
                   int view_steps, int sun_steps, out vec3 transmittance) {
  return integrate_ray_by(0, atmosphere, origin, direction, sun, view_steps, sun_steps, transmittance);
}

vec3 integrate_ray_gauss(AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun,
                         int view_steps, int sun_steps, out vec3 transmittance) {
  return integrate_ray_by(1, atmosphere, origin, direction, sun, view_steps, sun_steps, transmittance);
}

/*
 * integrate_ray with the quadrature chosen by its index in atmos.QUADRATURES: shaders pass
 * the compile-time constant ATMOS_QUADRATURE, so that the compiler drops the other scheme
 * (a shader holding both runs the midpoint scheme at half speed on llvmpipe).
 */
vec3 integrate_ray_with(int quadrature, AtmosphereParameters atmosphere, vec3 origin, vec3 direction, vec3 sun,
                        int view_steps, int sun_steps, out vec3 transmittance) {
  return integrate_ray_by(quadrature, atmosphere, origin, direction, sun, view_steps, sun_steps, transmittance);
}
