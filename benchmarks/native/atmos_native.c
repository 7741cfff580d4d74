/* atmos_native.c: a hand-written C99 version of atmos._integrator.integrate_ray.
 *
 * The same single-scattering scheme (O'Neil, GPU Gems 2 ch. 16, after Nishita 1993) and
 * the same discretisation, formula for formula: ray/sphere roots t^2 + 2bt + c = 0; the
 * view segment measured from x0 = o + t_near d; `view_steps` midpoint samples with
 * |x|^2 = |x0|^2 + t(2 x0.d + t); the view density lengths as the running midpoint sum
 * ds*(cumsum(rho) - rho/2); per sample a sun ray, in the planet's shadow when
 * x.s < 0 and (x.s)^2 > |x|^2 - R_p^2, else `sun_steps` midpoint samples with
 * |x + t s|^2 = |x|^2 + t(2 x.s + t); two density lengths (Rayleigh, Mie) turned into
 * per-channel extinction only at the end; the Cornette-Shanks phase functions; the
 * surface term I_e exp(-tau) where the planet is hit.  Only the radiance is returned.
 *
 * float32 by default; compile with -DATMOS_DOUBLE for double (then every `real*` below is
 * a double*).  OpenMP (if compiled with -fopenmp) parallelises over rays; rays that miss
 * the atmosphere are written as 0 without further work.
 *
 * params[] is packed in schema order (atmos.PARAMETERS), RGB fields as three values:
 *   planet_radius, atmosphere_radius, K_R, K_M, g, H_R, H_M,
 *   wavelengths[3], sun_intensity[3], surface_color[3],
 *   K_MA, K_O[3], ozone_height, ozone_half_width, surface_albedo[3],
 *   angstrom_exponent, g2, g2_weight                                  (28 values)
 * atmos_param_layout() returns that layout as text so the caller can check it. This is
 * O'Neil's single scattering only: the absorption, ground-albedo, Angstrom and second-lobe
 * rows are packed but not used, and the caller (benchmarks/native_vs_jax.py) only passes atmospheres where they are 0.
 *
 *   gcc -O3 -march=native -ffast-math -fopenmp -shared -fPIC atmos_native.c -o libatmos_native.so -lm
 */

#include <math.h>
#include <stddef.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#ifdef ATMOS_DOUBLE
typedef double real;
#define SQRT sqrt
#define EXP exp
#define POW pow
#else
typedef float real;
#define SQRT sqrtf
#define EXP expf
#define POW powf
#endif

#if defined(_WIN32)
#define ATMOS_API __declspec(dllexport)
#else
#define ATMOS_API __attribute__((visibility("default")))
#endif

enum {
    P_PLANET_RADIUS, P_ATMOSPHERE_RADIUS, P_K_R, P_K_M, P_G, P_H_R, P_H_M,
    P_WAVELENGTHS, P_SUN_INTENSITY = P_WAVELENGTHS + 3, P_SURFACE_COLOR = P_SUN_INTENSITY + 3,
    P_K_MA = P_SURFACE_COLOR + 3, P_K_O, P_OZONE_HEIGHT = P_K_O + 3, P_OZONE_HALF_WIDTH, P_SURFACE_ALBEDO,
    P_ANGSTROM_EXPONENT = P_SURFACE_ALBEDO + 3, P_G2, P_G2_WEIGHT,
    P_COUNT
};

ATMOS_API const char *atmos_param_layout(void)
{
    return "planet_radius:1,atmosphere_radius:1,K_R:1,K_M:1,g:1,H_R:1,H_M:1,"
           "wavelengths:3,sun_intensity:3,surface_color:3,"
           "K_MA:1,K_O:3,ozone_height:1,ozone_half_width:1,surface_albedo:3,"
           "angstrom_exponent:1,g2:1,g2_weight:1";
}

ATMOS_API int atmos_param_count(void) { return P_COUNT; }

/* sizeof(real): 4 for the float32 build, 8 for -DATMOS_DOUBLE. */
ATMOS_API int atmos_real_size(void) { return (int)sizeof(real); }

/* Threads for later atmos_render calls (no-op without OpenMP); returns the thread count in use. */
ATMOS_API int atmos_set_num_threads(int n)
{
#ifdef _OPENMP
    if (n > 0) omp_set_num_threads(n);
    return omp_get_max_threads();
#else
    (void)n;
    return 1;
#endif
}

static real safe_sqrt(real x) { return x > 0 ? SQRT(x) : (real)0; }

/* Cornette-Shanks: 3(1-g^2)/(2(2+g^2)) (1+mu^2)/(1+g^2-2g mu)^(3/2). */
static real phase_function(real mu, real g)
{
    real g2 = g * g;
    real den = (real)1 + g2 - (real)2 * g * mu;
    return (real)1.5 * ((real)1 - g2) / ((real)2 + g2) * ((real)1 + mu * mu) / (den * SQRT(den));
}

static real dot3(const real *a, const real *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* Radiance of n rays: origins, directions (n*3, unit directions), sun (3, normalised here),
 * params (P_COUNT, schema order), step counts >= 1; writes radiance[n*3]. */
ATMOS_API void atmos_render(int n, const real *origins, const real *directions, const real *sun,
                            const real *params, int view_steps, int sun_steps, real *radiance)
{
    const real R_p = params[P_PLANET_RADIUS], R_a = params[P_ATMOSPHERE_RADIUS];
    const real R_p2 = R_p * R_p, R_a2 = R_a * R_a;
    const real inv_H_R = (real)1 / params[P_H_R], inv_H_M = (real)1 / params[P_H_M];
    const real g = params[P_G];
    const real K_M = params[P_K_M];
    const real four_pi = (real)(4.0 * 3.14159265358979323846);
    const real beta_M = four_pi * K_M;
    real K_R[3], beta_R[3], I_s[3], I_e[3];
    for (int c = 0; c < 3; ++c) {
        K_R[c] = params[P_K_R] * POW(params[P_WAVELENGTHS + c], (real)-4);
        beta_R[c] = four_pi * K_R[c];
        I_s[c] = params[P_SUN_INTENSITY + c];
        I_e[c] = params[P_SURFACE_COLOR + c];
    }
    real s[3] = {sun[0], sun[1], sun[2]};
    {
        real norm = SQRT(dot3(s, s));
        for (int k = 0; k < 3; ++k) s[k] /= norm;
    }
    const real inv_V = (real)1 / (real)view_steps, inv_S = (real)1 / (real)sun_steps;

#ifdef _OPENMP
#pragma omp parallel for schedule(dynamic, 256)
#endif
    for (int i = 0; i < n; ++i) {
        const real *o = origins + 3 * (ptrdiff_t)i;
        const real *d = directions + 3 * (ptrdiff_t)i;
        real *out = radiance + 3 * (ptrdiff_t)i;
        out[0] = out[1] = out[2] = 0;

        /* -- the view segment [t_near, t_end] -- */
        real b = dot3(o, d), r2 = dot3(o, o);
        real disc_a = b * b - (r2 - R_a2);
        if (!(disc_a > 0)) continue;                    /* misses the atmosphere */
        real root_a = SQRT(disc_a);
        real t_in = -b - root_a, t_out = -b + root_a;
        if (!(t_out > 0)) continue;                     /* atmosphere behind the camera */
        real disc_p = b * b - (r2 - R_p2);
        /* The near root as c / (far root), without cancellation (ray_sphere). */
        real t_ground = b < 0 ? (r2 - R_p2) / (-b + safe_sqrt(disc_p)) : -b - safe_sqrt(disc_p);
        int hit_planet = (disc_p > 0) && (t_ground > 0);
        real t_near = t_in > 0 ? t_in : (real)0;
        real t_end = hit_planet ? t_ground : t_out;
        real length = t_end - t_near;
        real ds = length * inv_V;

        real x0[3] = {o[0] + t_near * d[0], o[1] + t_near * d[1], o[2] + t_near * d[2]};
        /* q = |x|² − R_p², carried instead of |x|² (heights as q / (r + R_p)). The camera's
           and x_0's q are plain differences here: -ffast-math would undo the compensated
           sum JAX uses, and in this benchmark's space view nothing cancels. */
        real b0 = dot3(x0, d), q0 = dot3(x0, x0) - R_p2;
        real mu = dot3(d, s), b_sun0 = dot3(x0, s);

        real cum_R = 0, cum_M = 0;
        real acc_R[3] = {0, 0, 0}, acc_M[3] = {0, 0, 0};
        for (int v = 0; v < view_steps; ++v) {
            real t = length * (((real)v + (real)0.5) * inv_V);
            real q = q0 + t * ((real)2 * b0 + t);
            real h = q / (SQRT(R_p2 + q) + R_p);
            real rho_R = EXP(-h * inv_H_R), rho_M = EXP(-h * inv_H_M);
            cum_R += rho_R;
            cum_M += rho_M;
            real view_R = ds * (cum_R - (real)0.5 * rho_R);
            real view_M = ds * (cum_M - (real)0.5 * rho_M);

            /* -- the sun ray from this sample -- */
            real b_sun = b_sun0 + t * mu;
            if (b_sun < 0 && b_sun * b_sun > q) continue;   /* planet's shadow */
            real c_exit = q - (R_a2 - R_p2);
            real root_exit = safe_sqrt(b_sun * b_sun - c_exit);
            real t_exit = b_sun < 0 ? -b_sun + root_exit : c_exit / (-b_sun - root_exit);
            real sun_length = t_exit > 0 ? t_exit : (real)0;
            real sum_R = 0, sum_M = 0;
            for (int k = 0; k < sun_steps; ++k) {
                real ts = sun_length * (((real)k + (real)0.5) * inv_S);
                real q_sun = q + ts * ((real)2 * b_sun + ts);
                real hs = q_sun / (SQRT(R_p2 + q_sun) + R_p);
                sum_R += EXP(-hs * inv_H_R);
                sum_M += EXP(-hs * inv_H_M);
            }
            real sun_ds = sun_length * inv_S;
            real depth_R = view_R + sun_ds * sum_R, depth_M = view_M + sun_ds * sum_M;
            for (int c = 0; c < 3; ++c) {
                real attenuation = EXP(-(beta_R[c] * depth_R + beta_M * depth_M));
                acc_R[c] += rho_R * attenuation;
                acc_M[c] += rho_M * attenuation;
            }
        }

        real F_R = phase_function(mu, 0), F_M = phase_function(mu, g);
        for (int c = 0; c < 3; ++c) {
            real in_scattered = I_s[c] * (K_R[c] * F_R * (ds * acc_R[c]) + K_M * F_M * (ds * acc_M[c]));
            real surface = 0;
            if (hit_planet) surface = I_e[c] * EXP(-(beta_R[c] * (ds * cum_R) + beta_M * (ds * cum_M)));
            out[c] = in_scattered + surface;
        }
    }
}
