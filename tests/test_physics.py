"""The renderer against closed forms, limits, convergence rates and its own derivatives.

Each test says in one sentence which property of the physics contract it checks.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ray_at_impact, ray_catalogue, tree_allclose, tree_isfinite, unit

import atmos
from atmos._integrator import phase_function

GS = [-0.9, -0.5, 0.0, 0.3, 0.76, 0.95]
QUADRATURES = atmos.QUADRATURES
# Gauss–Legendre nodes on [-1, 1], computed once (the eigenvalue solve is O(n²)).
NODES, WEIGHTS = np.polynomial.legendre.leggauss(1000)


def one_ray(atmosphere, origin, direction, sun, **steps):
    """Radiance and transmittance of a single ray as float64 NumPy arrays."""
    radiance, transmittance = atmos.render_rays(
        atmosphere, np.asarray(origin)[None], np.asarray(direction)[None], sun, return_transmittance=True, **steps
    )
    return np.asarray(radiance[0], np.float64), np.asarray(transmittance[0], np.float64)


# -- the phase function -------------------------------------------------------------------


@pytest.mark.parametrize("g", GS)
def test_phase_function_integrates_to_4pi(x64, g):
    """∮F(θ, g) dΩ = 2π∫F dμ = 4π for every asymmetry (Gauss–Legendre, 1000 nodes)."""
    total = 2 * math.pi * np.sum(WEIGHTS * phase_function(NODES, g))  # NumPy in, NumPy out
    assert total == pytest.approx(4 * math.pi, rel=1e-9)


def test_phase_function_rayleigh_and_asymmetry(x64):
    """g = 0 is the Rayleigh phase ¾(1+μ²), and g > 0 favours forward scattering (mean cosine > 0)."""
    mu = np.linspace(-1, 1, 11)
    assert np.allclose(phase_function(mu, 0.0), 0.75 * (1 + mu**2), rtol=1e-14)
    for g in GS:
        mean_cos = np.sum(WEIGHTS * NODES * phase_function(NODES, g)) / 2
        assert np.sign(mean_cos) == np.sign(g)


# -- closed forms ---------------------------------------------------------------------------


def thin_uniform(**overrides):
    """An optically thin (K ~ 1e-13), uniform (H = 1e9 km) earth-sized atmosphere."""
    return atmos.preset("earth", K_R=1e-13, K_M=3e-13, H_R=1e9, H_M=1e9, g=0.6, surface_color=[0.1, 0.2, 0.3], **overrides)


def thin_expected(atm, direction, sun, chord):
    mu = float(np.dot(direction, sun))
    K_R = float(atm.K_R) / np.asarray(atm.wavelengths) ** 4
    scatter = K_R * float(phase_function(mu, 0.0)) + float(atm.K_M) * float(phase_function(mu, float(atm.g)))
    return np.asarray(atm.sun_intensity) * scatter * chord


@pytest.mark.parametrize("quadrature", QUADRATURES)
@pytest.mark.parametrize("steps", [(1, 1), (16, 8)])
@pytest.mark.parametrize("mu", [1.0, -1.0])
def test_optically_thin_uniform_chord_through_atmosphere(x64, steps, mu, quadrature):
    """With no extinction and constant density, I = I_s Σ K_c F_c × chord, at any step count."""
    atm = thin_uniform()
    R_a = float(atm.atmosphere_radius)
    impact = 6390.0
    origin, direction = ray_at_impact(atm, impact)
    sun = mu * direction  # along the ray: no sample can be in the planet's shadow
    chord = 2 * math.sqrt(R_a**2 - impact**2)
    radiance, transmittance = one_ray(atm, origin, direction, sun, view_steps=steps[0], sun_steps=steps[1],
                                      quadrature=quadrature)
    np.testing.assert_allclose(radiance, thin_expected(atm, direction, sun, chord), rtol=1e-5)
    np.testing.assert_allclose(transmittance, 1.0, atol=1e-4)


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_optically_thin_uniform_from_inside_to_ground(x64, quadrature):
    """From inside the atmosphere down to the ground: chord to the surface plus I_e·e^{−τ} ≈ I_e."""
    atm = thin_uniform()
    R_p = float(atm.planet_radius)
    origin = np.array([0.0, 0.0, R_p + 20.0])
    direction = np.array([0.0, 0.0, -1.0])
    sun = unit([0.0, 1.0, 1.0])
    radiance, transmittance = one_ray(atm, origin, direction, sun, quadrature=quadrature)
    expected = thin_expected(atm, direction, sun, 20.0) + np.asarray(atm.surface_color)
    np.testing.assert_allclose(radiance, expected, rtol=1e-6)
    np.testing.assert_array_equal(transmittance, 0.0)  # the planet is opaque


def plane_parallel_reference(beta, K, F, H, mu_s, I_s):
    """L = I_s K F H e^{−τ0}(1 − e^{−τ0 a})/(τ0 a), τ0 = βH, a = 1/μ_s − 1."""
    tau0 = beta * H
    a = 1.0 / mu_s - 1.0
    return I_s * K * F * H * np.exp(-tau0) * (-np.expm1(-tau0 * a)) / (tau0 * a)


@pytest.mark.parametrize(("quadrature", "steps", "rtol"), [("midpoint", 2048, 2e-4), ("gauss", 16, 2e-4)])
@pytest.mark.parametrize("component", ["rayleigh", "mie"])
@pytest.mark.parametrize("mu_s", [0.9, 0.5, 0.25])
def test_plane_parallel_limit_zenith_sky(x64, component, mu_s, quadrature, steps, rtol):
    """On a huge planet, the zenith sky from the ground matches the plane-parallel closed form:
    midpoint sums need 2048 steps for 2e-4, Gauss–Legendre nodes 16."""
    R_p = 1e7
    H = 8.0 if component == "rayleigh" else 1.2
    fields = dict(planet_radius=R_p, atmosphere_radius=R_p + 22 * H, g=0.7, H_R=H, H_M=H)
    if component == "rayleigh":
        atm = atmos.Atmosphere(**fields, K_R=atmos.preset("earth").K_R, K_M=0.0)
    else:
        atm = atmos.Atmosphere(**fields, K_R=0.0, K_M=3e-3)
    origin = np.array([0.0, 0.0, R_p + 1e-6])
    direction = np.array([0.0, 0.0, 1.0])
    sun = np.array([math.sqrt(1 - mu_s**2), 0.0, mu_s])
    radiance, _ = one_ray(atm, origin, direction, sun, view_steps=steps, sun_steps=steps, quadrature=quadrature)
    lam4 = np.asarray(atm.wavelengths) ** 4
    if component == "rayleigh":
        K, g = float(atm.K_R) / lam4, 0.0
    else:
        K, g = float(atm.K_M) * np.ones(3), 0.7
    expected = plane_parallel_reference(4 * math.pi * K, K, float(phase_function(mu_s, g)), H, mu_s, np.asarray(atm.sun_intensity))
    np.testing.assert_allclose(radiance, expected, rtol=rtol)


def test_no_atmosphere_shows_the_surface(x64):
    """With K_R = K_M = 0 a ground hit shows exactly I_e, a miss is black with transmittance 1."""
    atm = atmos.preset("earth", K_R=0.0, K_M=0.0, surface_color=[0.2, 0.4, 0.6])
    cases = ray_catalogue(atm)
    radiance, _ = one_ray(atm, *cases["space_to_ground"])
    np.testing.assert_allclose(radiance, [0.2, 0.4, 0.6], rtol=1e-12)
    radiance, transmittance = one_ray(atm, *cases["space_miss"])
    np.testing.assert_array_equal(radiance, 0.0)
    np.testing.assert_array_equal(transmittance, 1.0)


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_night_side_is_dark(x64, quadrature):
    """A view segment entirely in the planet's shadow scatters nothing: only I_e·e^{−τ} remains."""
    atm = atmos.preset("earth", surface_color=[0.1, 0.1, 0.1])
    origin, direction, sun = ray_catalogue(atm)["night_side"]
    radiance, _ = one_ray(atm, origin, direction, sun, quadrature=quadrature)
    _, transmittance = one_ray(atm.replace(surface_color=0.0), origin, direction, sun, quadrature=quadrature)
    # Transmittance of a ground hit is 0 (opaque), so recover e^{−τ} from the surface term.
    assert np.all(radiance > 0) and np.all(radiance < 0.1)
    no_scatter = atm.replace(K_R=0.0, K_M=0.0)
    assert np.all(radiance < one_ray(no_scatter, origin, direction, sun, quadrature=quadrature)[0])
    np.testing.assert_array_equal(transmittance, 0.0)
    dark, _ = one_ray(atm.replace(surface_color=0.0), origin, direction, sun, quadrature=quadrature)
    np.testing.assert_array_equal(dark, 0.0)


@pytest.mark.parametrize(("quadrature", "steps", "rtol"), [("midpoint", (4096, 1), 1e-5), ("gauss", (8, 8), 5e-4),
                                                         ("gauss", (16, 8), 1e-5)])
def test_transmittance_through_the_limb_matches_optical_depth(x64, quadrature, steps, rtol):
    """Background transmittance along a limb ray equals exp(−τ) from an independent quadrature
    (midpoint sums with 4096 cells; the gauss scheme with 8 view nodes to 5e-4, with 16 to 1e-5)."""
    atm = atmos.preset("earth")
    R_p, R_a = float(atm.planet_radius), float(atm.atmosphere_radius)
    impact = R_p + 5.0
    origin, direction = ray_at_impact(atm, impact)
    _, transmittance = one_ray(atm, origin, direction, direction, view_steps=steps[0], sun_steps=steps[1],
                               quadrature=quadrature)
    half = math.sqrt(R_a**2 - impact**2)
    s, w = np.polynomial.legendre.leggauss(400)
    # Split at the tangent point, where the density peaks.
    depth_R = depth_M = 0.0
    for lo, hi in ((-half, 0.0), (0.0, half)):
        x = 0.5 * (hi - lo) * s + 0.5 * (hi + lo)
        h = np.sqrt(impact**2 + x**2) - R_p
        depth_R += 0.5 * (hi - lo) * np.sum(w * np.exp(-h / float(atm.H_R)))
        depth_M += 0.5 * (hi - lo) * np.sum(w * np.exp(-h / float(atm.H_M)))
    beta_R = 4 * math.pi * float(atm.K_R) / np.asarray(atm.wavelengths) ** 4
    expected = np.exp(-(beta_R * depth_R + 4 * math.pi * float(atm.K_M) * depth_M))
    np.testing.assert_allclose(transmittance, expected, rtol=rtol)


# -- convergence ----------------------------------------------------------------------------

SMOOTH = ["space_limb", "ground_zenith", "space_to_ground"]


@pytest.mark.parametrize("name", SMOOTH)
def test_second_order_convergence(x64, name):
    """On smooth rays the error falls ~4× per doubling of both step counts (midpoint sums)."""
    atm = atmos.preset("earth")
    origin, direction, sun = ray_catalogue(atm)[name]
    reference, _ = one_ray(atm, origin, direction, sun, view_steps=4096, sun_steps=2048)
    errors = [
        np.max(np.abs(one_ray(atm, origin, direction, sun, view_steps=v, sun_steps=v // 2)[0] - reference))
        for v in (32, 64, 128, 256)
    ]
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.0) & (ratios < 5.5)), ratios


GAUSS_CASES = ["space_limb", "space_to_ground", "terminator", "ground_zenith", "ground_horizon", "ground_twilight",
               "inside_up_grazing"]


@pytest.mark.parametrize("name", GAUSS_CASES)
def test_gauss_at_16x8_matches_a_converged_midpoint_reference(x64, name):
    """The gauss scheme at the default 16×8 is within 0.5% of midpoint sums at 4096×2048 —
    across the terminator and at grazing sun too, where 16×8 midpoint sums are off by more."""
    atm = atmos.preset("earth")
    origin, direction, sun = ray_catalogue(atm)[name]
    reference, _ = one_ray(atm, origin, direction, sun, view_steps=4096, sun_steps=2048)
    gauss, _ = one_ray(atm, origin, direction, sun, quadrature="gauss")
    assert np.max(np.abs(gauss - reference)) <= 5e-3 * np.max(reference), name


def test_shadow_interval_is_the_cylinder_crossing():
    """The shadowed stretch found in closed form starts and ends on the shadow cylinder
    |x|² − (x·s)² = R_p² on its night side, and is empty for a ray that stays lit."""
    from atmos._integrator import _shadow_interval

    R_p = 6360.0
    sun = np.array([1.0, 0.0, 0.0])
    x0 = np.array([-3000.0, -6400.0, 100.0])  # behind the planet, crossing its shadow along +y
    d = unit([0.05, 1.0, 0.0])
    length = 12800.0
    with jax.enable_x64(True):
        t_a, t_b = (float(t) for t in _shadow_interval(x0 @ d, x0 @ x0 - R_p**2, x0 @ sun, d @ sun, R_p, length))
    for t in (t_a, t_b):
        x = x0 + t * d
        assert abs(x @ x - (x @ sun) ** 2 - R_p**2) < 1e-6 * R_p**2 and x @ sun < 0
    assert 0 < t_a < t_b < length
    lit_x0 = np.array([3000.0, -6400.0, 100.0])  # the day side: never shadowed
    with jax.enable_x64(True):
        t_a, t_b = (float(t) for t in _shadow_interval(lit_x0 @ d, lit_x0 @ lit_x0 - R_p**2, lit_x0 @ sun, d @ sun, R_p, length))
    assert t_a == t_b == length


# -- symmetry and consistency --------------------------------------------------------------


def test_rotation_invariance(x64):
    """Rotating rays and sun together leaves the radiance unchanged (the planet is a sphere)."""
    atm = atmos.preset("earth")
    cases = ray_catalogue(atm)
    origins = np.stack([c[0] for c in cases.values()])
    directions = np.stack([c[1] for c in cases.values()])
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    for name, (o, d, s) in cases.items():
        for quadrature in QUADRATURES:
            base = one_ray(atm, o, d, s, quadrature=quadrature)[0]
            turned = one_ray(atm, q @ o, q @ d, q @ s, quadrature=quadrature)[0]
            np.testing.assert_allclose(turned, base, rtol=1e-8, atol=1e-12, err_msg=f"{name} {quadrature}")
    assert origins.shape == directions.shape


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_float32_matches_float64(quadrature):
    """The float32 default agrees with float64 to ~1e-4 relative on the catalogue."""
    atm = atmos.preset("earth")
    for name, (o, d, s) in ray_catalogue(atm).items():
        if name in ("tangent_atmosphere", "tangent_planet", "ground_down"):
            # A tangent ray's segment length is ill-conditioned by construction; ground_down
            # crosses 4 m of air from 2 m up, and float32 resolves heights at Earth radius
            # only to 0.5 m (one ulp of 6360 km): use float64 there.
            continue
        r32 = one_ray(atm, o, d, s, quadrature=quadrature)[0]
        with jax.enable_x64(True):
            r64 = one_ray(atm, o, d, s, quadrature=quadrature)[0]
        scale = max(np.max(r64), 1e-6)
        assert np.max(np.abs(r32 - r64)) / scale < 2e-3, name


def test_render_matches_render_rays_and_traced_path(x64):
    """render (compacted to rays that meet the atmosphere) equals render_rays on every pixel,
    and the traced path under jax.jit gives the same image (float64, so that only the logic
    of compaction and tiling is compared, not two compilations' rounding)."""
    scene_atm = atmos.preset("earth")
    camera = atmos.Camera([0, 0, 21896.0], [0, 0, 0], [0, 1, 0], 45.0, 40, 24)
    sun = [1.0, 0.3, 0.5]
    image = atmos.render(scene_atm, camera, sun, tile_size=256)
    o, d = atmos.camera_rays(camera)
    full = atmos.render_rays(scene_atm, o.reshape(-1, 3), d.reshape(-1, 3), sun).reshape(image.shape)
    np.testing.assert_allclose(image, full, rtol=1e-10, atol=1e-15)
    traced = jax.jit(lambda a: atmos.render(a, camera, sun, tile_size=256))(scene_atm)
    np.testing.assert_allclose(traced, image, rtol=1e-10, atol=1e-15)
    assert float(image.max()) > 0.1 and float(image[0, 0].max()) == 0.0


# -- derivatives -----------------------------------------------------------------------------


#: The steps of every Jacobian test below: an odd view count, so that the shadow-boundary ray
#: has a midpoint sample exactly on the shadow cylinder. With one step count, the tests of one
#: (preset, precision, quadrature) need one compiled program — the generic JVP of the loops
#: (every parameter, radii included), up to a minute to compile for gauss — and under
#: pytest-xdist (``--dist loadgroup``) the tests of one :func:`jacobian_group` run in one
#: worker instead of each worker compiling it.
DERIVATIVE_STEPS = dict(view_steps=15)


def jacobian_group(preset, precision, quadrature):
    return pytest.mark.xdist_group(f"jacobian-{preset}-{precision}-{quadrature}")


def jacobian(atm, origin, direction, sun, **options):
    """The Jacobian of one ray's radiance with respect to every parameter and to the sun's
    direction (one program: both take the generic derivative, through the radii)."""
    def radiance(a, s):
        return atmos.render_rays(a, origin[None], direction[None], s, **DERIVATIVE_STEPS, **options)
    return jax.jacfwd(radiance, argnums=(0, 1))(atm, jnp.asarray(sun))


def derivative_atmosphere(preset="earth"):
    """The preset of the Jacobian tests, with an emitting ground."""
    return atmos.preset(preset, surface_color=[0.1, 0.2, 0.3])


#: (name, precision, quadrature) of every ray of the catalogue in each configuration.
JACOBIAN_CASES = [pytest.param(name, precision, quadrature, id=f"{name}-{precision}-{quadrature}",
                               marks=jacobian_group("earth", precision, quadrature))
                  for quadrature in QUADRATURES for precision in ("float32", "float64") for name in ray_catalogue()]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "precision", "quadrature"), JACOBIAN_CASES)
def test_jacobian_finite_everywhere(precision, name, quadrature):
    """Derivatives w.r.t. every parameter are finite on misses, tangents, shadow and the ground."""
    with jax.enable_x64(precision == "float64"):
        atm = derivative_atmosphere()
        origin, direction, sun = ray_catalogue(atm)[name]
        assert tree_isfinite(jacobian(atm, origin, direction, sun, quadrature=quadrature))


@pytest.mark.parametrize("quadrature", [pytest.param(q, marks=jacobian_group("earth", "float64", q))
                                        for q in QUADRATURES])
def test_jacobian_finite_on_the_shadow_boundary(x64, quadrature):
    """A sample exactly on the shadow cylinder's surface (odd step count, symmetric segment)."""
    atm = derivative_atmosphere()
    R_p = float(atm.planet_radius)
    origin = np.array([-300.0, -3000.0, R_p])
    direction = np.array([0.0, 1.0, 0.0])
    assert tree_isfinite(jacobian(atm, origin, direction, np.array([1.0, 0.0, 0.0]), quadrature=quadrature))


FD_CASES = ["space_limb", "ground_zenith", "ground_horizon", "space_to_ground"]


@pytest.mark.parametrize(("preset", "quadrature"), [pytest.param(p, q, marks=jacobian_group(p, "float64", q))
                                                    for p in ("earth", "earth_full") for q in QUADRATURES])
@pytest.mark.parametrize("name", FD_CASES)
def test_forward_mode_matches_central_differences(x64, name, quadrature, preset):
    """jacfwd of the radiance agrees with 4th-order central finite differences for every
    parameter component (float64), with and without absorption and a lit ground; a
    parameter at its closed lower bound of 0 (no absorption) has no two-sided difference
    and is skipped there."""
    atm = derivative_atmosphere(preset)
    origin, direction, sun = ray_catalogue(atm)[name]
    jac, _ = jacobian(atm, origin, direction, sun, quadrature=quadrature)

    def radiance_at(key, value):
        return one_ray(atm.replace(**{key: value}), origin, direction, sun, quadrature=quadrature,
                       **DERIVATIVE_STEPS)[0]

    for p in atmos.PARAMETERS:
        value = np.asarray(getattr(atm, p.key), dtype=np.float64)
        for k in range(p.size):
            if p.lower == 0.0 and value.flat[k] == 0.0:
                continue
            # Steps large enough that rounding stays far below the derivative; radii get
            # 0.8 m so the 2 m ground camera stays above the surface at R_p + 2·step. The
            # ozone tent is piecewise linear in its height and width at the view samples: a
            # difference across a sample's kink is not the (one-sided) derivative, so its
            # steps are 0.25 m (at 25 m, with 15 or 17 view steps, one of the four rays had a
            # sample that close to a kink; at 0.25 m none has, with either step count).
            relative = 1e-5 if p.key.startswith("ozone_") else 1e-3
            step = 8e-4 if "radius" in p.key else relative * max(abs(float(value.flat[k])), 1e-3)
            shifted = []
            for m in (2, 1, -1, -2):
                v = value.copy()
                v.flat[k] += m * step
                shifted.append(radiance_at(p.key, v))
            fd = (-shifted[0] + 8 * shifted[1] - 8 * shifted[2] + shifted[3]) / (12 * step)
            exact = np.asarray(getattr(jac, p.key))[0]
            exact = exact if p.shape == () else exact[:, k]
            # Rounding noise of the stencil: a few ulps of the radiance over the step.
            noise = 1e3 * np.finfo(np.float64).eps * np.max(np.abs(shifted)) / step
            atol = 1e-7 * np.max(np.abs(fd)) + noise
            np.testing.assert_allclose(exact, fd, rtol=1e-6, atol=atol, err_msg=f"{name}: {p.key}[{k}]")


@pytest.mark.slow
@pytest.mark.parametrize("quadrature", [pytest.param(q, marks=pytest.mark.xdist_group(f"hand-written-{q}"))
                                        for q in QUADRATURES])
@pytest.mark.parametrize("preset", ["earth", "earth_full"])
def test_hand_written_derivative_equals_autodiff(x64, preset, quadrature):
    """Either scheme's one-pass derivative (custom_jvp) equals JAX differentiating the loop
    itself, forward and reverse, ray by ray over the whole catalogue, for every parameter it
    carries (with absorption and a lit ground too); a wrong carried sum, or gauss line-depth
    nodes that move with H and were not differentiated, would show here."""
    from atmos._integrator import FULL_PHYSICS, Medium, _integrate, integrate_ray

    atm = derivative_atmosphere(preset)
    medium = Medium(Medium.of(atm, jnp.float64).values, FULL_PHYSICS)
    rays = catalogue_arrays(atm)
    for derivative in (ray_jacobian, ray_gradient):
        assert tree_allclose(derivative_per_ray(medium, rays, derivative, integrate_ray, quadrature),
                             derivative_per_ray(medium, rays, derivative, _integrate, quadrature), rtol=1e-10, atol=1e-300)


def ray_jacobian(f, carried):
    """The Jacobian of radiance and transmittance."""
    return jax.jacfwd(f)(carried)


def ray_gradient(f, carried):
    """The gradient of the summed radiance."""
    return jax.grad(lambda c: f(c)[0].sum())(carried)


@functools.partial(jax.jit, static_argnums=(2, 3, 4))
def derivative_per_ray(medium, rays, derivative, integrator, quadrature):
    """``derivative`` of ``integrator``'s radiance and transmittance with respect to the
    parameters its loop carries, ray by ray, at 16×8 steps: one compiled program for the
    catalogue (vmapped), and the medium an argument, so that both presets share it (eagerly,
    reverse mode through the gauss rule compiles each primitive of the loops' partial
    evaluation separately: slow, and one CI run crashed inside XLA there)."""
    from atmos._integrator import _CARRIED

    def one(o, d, s):
        return derivative(lambda c: integrator(medium.replace(**c), o, d, s, 16, 8, quadrature),
                          {k: medium[k] for k in _CARRIED})
    return jax.vmap(one)(*rays)


#: Small multiple-scattering tables: the derivative's plumbing, not the tables' accuracy (the
#: default orders, so that the higher orders' coarser grid is in the derivative too). Degree 2:
#: the harmonics are one code at every degree, and the default 6's unrolled polynomials at
#: every lookup site made the two multiple-scattering cases below take 57 s and 44 s against
#: 45 s and 34 s (alone, a cold compilation cache; 96-100 s each in CI beside another worker).
SMALL_TABLES = dict(transmittance=(8, 16), multiple=(6, 6), ground_directions=2, sky_directions=3, azimuths=3,
                    steps=4, degree=2,
                    higher=dict(texels=(4, 6), ground_directions=2, sky_directions=3, azimuths=2, steps=4, degree=2))


def catalogue_arrays(atm):
    """The ray catalogue as three stacked (n, 3) arrays."""
    cases = list(ray_catalogue(atm).values())
    return tuple(jnp.asarray(np.stack([case[i] for case in cases])) for i in range(3))


#: (quadrature, preset, scattering, (absorbing, lit_ground)): the physics switches, and the
#: tables with all terms and with none. Single scattering with every term is the test above
#: (its FULL_PHYSICS, ray by ray and in reverse mode too), so it is not repeated here: each case
#: compiles three derivative programs. The tables' cases run with midpoint only: the lookup is
#: one code for both schemes (a midpoint march of the view ray at its view steps) and both
#: derivatives differentiate it generically; the scheme's own sums are the single cases'.
SWITCHES = [pytest.param(quadrature, "earth_full", scattering, physics,
                         id=f"{scattering}-{'absorbing' if physics[0] else 'clear'}-{'lit' if physics[1] else 'dark'}-{quadrature}")
            for scattering, physics in [("single", (False, False)), ("single", (True, False)), ("single", (False, True)),
                                        ("multiple", (True, True)), ("multiple", (False, False))]
            for quadrature in QUADRATURES if scattering == "single" or quadrature == "midpoint"]


@pytest.mark.slow
@pytest.mark.parametrize(("quadrature", "preset", "scattering", "physics"), SWITCHES)
def test_hand_written_derivative_equals_autodiff_for_every_switch(x64, quadrature, preset, scattering, physics):
    """On the whole ray catalogue at once, the one-pass derivative equals JAX's for every
    physics switch (absorption, lit ground) and with multiple-scattering tables built from
    the same parameters (their tangents go through the generic lookup): a switch whose
    partial sums were dropped, or a lookup that lost the tables' tangents, would differ."""
    from atmos._integrator import _CARRIED, Medium, Physics, TableSizes, _integrate, integrate_ray, scattering_tables
    from atmos._integrator._multiple import HigherOrders

    atm = derivative_atmosphere(preset)
    medium = Medium(Medium.of(atm, jnp.float64).values, Physics(*physics))
    carried = {k: medium[k] for k in _CARRIED}
    origins, directions, suns = catalogue_arrays(atm)

    def rays(integrator):
        def f(c):
            m = medium.replace(**c)
            sizes = TableSizes(**{**SMALL_TABLES, "higher": HigherOrders(**SMALL_TABLES["higher"])})
            tables = scattering_tables(m, sizes) if scattering == "multiple" else None
            return jax.vmap(lambda o, d, s: integrator(m, o, d, s, tables))(origins, directions, suns)
        return f

    hand = rays(lambda m, o, d, s, t: integrate_ray(m, o, d, s, 16, 8, quadrature, t))
    generic = rays(lambda m, o, d, s, t: _integrate(m, o, d, s, 16, 8, quadrature, t))
    # Compiled: eager differentiation of the loops compiles each scan primitive on its own,
    # and two CI runs crashed inside XLA's compiler there.
    # The hand-written Jacobian and the values the JVP returns with it, from one program.
    jac_hand, primal = jax.jit(jax.jacfwd(lambda c: (hand(c), hand(c)), has_aux=True))(carried)
    jac_generic = jax.jit(jax.jacfwd(generic))(carried)
    assert tree_isfinite(jac_hand)
    assert tree_allclose(jac_hand, jac_generic, rtol=1e-10, atol=1e-300)
    # The values returned with the derivative are the forward pass's: bit for bit for
    # midpoint single scattering; otherwise to a few ulps (measured ≤ 4e-15), since XLA
    # compiles each gauss line depth, and the tables, together with their tangents and may
    # round their primals differently.
    rtol = 0.0 if (quadrature, scattering) == ("midpoint", "single") else 1e-13
    assert tree_allclose(primal, jax.jit(generic)(carried), rtol=rtol, atol=0.0)


# -- the edges of the valid range (issue 11) --------------------------------------------------


@pytest.mark.parametrize("quadrature", QUADRATURES)
@pytest.mark.parametrize("precision", ["float32", "float64"])
@pytest.mark.parametrize(
    ("radius", "height", "direction"),
    [
        pytest.param(32.0, 1e-6, unit([0.909, 0.0, -0.416]), id="small-planet-1e-6-shells-up"),
        pytest.param(6360.0, 1e-4, unit([0.0, 1.0, -0.01]), id="earth-10cm-up"),
        pytest.param(6360.0, 1e-9, unit([0.3, 0.0, -1.0]), id="earth-1-micron-up"),
    ],
)
def test_camera_on_the_surface_looking_down_sees_only_the_surface(precision, radius, height, direction, quadrature):
    """A camera on the surface in the working precision (float32 rounds 10 cm above Earth's
    radius to the radius itself) looking into the ground has an empty segment: radiance is
    I_e (to the rounding of a segment at most a few ulps long), transmittance 0, never NaN."""
    atm = atmos.Atmosphere(planet_radius=radius, atmosphere_radius=radius * 1.01, surface_color=[0.1, 0.2, 0.3])
    origin = np.array([0.0, 0.0, radius + height])
    with jax.enable_x64(precision == "float64"):
        radiance, transmittance = one_ray(atm, origin, direction, [0.0, 0.0, 1.0], quadrature=quadrature)
    np.testing.assert_allclose(radiance, [0.1, 0.2, 0.3], rtol=1e-3)
    np.testing.assert_array_equal(transmittance, 0.0)


def _earth(**changes):
    return atmos.preset("earth", **changes)


#: Valid scenes at the edges of what the float32 renderer represents: (atmosphere, sun).
EDGE_SCENES = [
    pytest.param(_earth(), [1e308, 1e308, 0.0], id="sun-1e308"),
    pytest.param(_earth(), [1e-30, 0.0, 0.0], id="sun-1e-30"),
    pytest.param(_earth(), [1e39, 0.0, 0.0], id="sun-1e39"),
    pytest.param(_earth(), [5e-324, 0.0, 5e-324], id="sun-subnormal"),
    pytest.param(_earth(K_R=1e10, K_M=1e10, wavelengths=0.01), [0.4, 0.6, 0.7], id="K-max-wavelength-min"),
    pytest.param(_earth(sun_intensity=1e20, surface_color=1e20, g=0.99899), [0.4, 0.6, 0.7], id="intensity-max-g-max"),
    pytest.param(_earth(wavelengths=1e4, g=-0.99899), [0.4, 0.6, 0.7], id="wavelength-max-g-min"),
    pytest.param(_earth(H_R=1e-6, H_M=1e-6), [0.4, 0.6, 0.7], id="H-min"),
    pytest.param(_earth(H_R=1e9, H_M=1e9, K_R=1e10, K_M=1e10), [0.4, 0.6, 0.7], id="H-max-K-max"),
]


@pytest.mark.parametrize("quadrature", QUADRATURES)
@pytest.mark.parametrize(("atm", "sun"), EDGE_SCENES)
def test_scenes_at_the_edges_of_the_valid_range_render_finite(atm, sun, quadrature):
    """Valid scenes whose float32 intermediates used to overflow (a huge or tiny sun vector,
    the largest K at the shortest wavelength, the largest intensities with |g| near its
    bound, the smallest and largest scale heights) render finite, non-negative radiance and
    a transmittance in [0, 1] from the ground, 10 cm up, and from space."""
    for position, look_at in (([0, 0, 6360.002], [0, 60, 6381]), ([0, 0, 6360.0001], [0, 100, 6360]),
                              ([0, 0, 21896.0], [0, 0, 0])):
        camera = atmos.Camera(position, look_at, [0, 0, 1] if position[2] < 7000 else [0, 1, 0], 70.0, 12, 8)
        radiance, transmittance = atmos.render(atm, camera, sun, quadrature=quadrature, return_transmittance=True)
        radiance, transmittance = np.asarray(radiance), np.asarray(transmittance)
        assert np.all(np.isfinite(radiance)) and np.all(radiance >= 0), (position, radiance)
        assert np.all((transmittance >= 0) & (transmittance <= 1)), position


def test_sun_direction_scale_changes_no_bit():
    """The sun direction is scaled on the host by a power of two before the renderer
    normalises it: any multiple 2^k of a vector renders bit-identically (float32 midpoint)."""
    atm = atmos.preset("earth")
    camera = atmos.Camera([0, 0, 6360.002], [0, 60, 6381], [0, 0, 1], 70.0, 8, 4)
    sun = np.array([0.4, 0.6, 0.7])
    image = np.asarray(atmos.render(atm, camera, sun))
    for k in (-1000, -130, -1, 1, 130, 1000):
        np.testing.assert_array_equal(np.asarray(atmos.render(atm, camera, np.ldexp(sun, k))), image)
