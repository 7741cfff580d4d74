"""Absorption, the lit ground and ``scattering="multiple"`` against closed forms, the
brute-force reference and their own derivatives.

Each test says in one sentence which property of the physics contract it checks.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ray_catalogue, tree_isfinite, unit

import atmos
import atmos.reference
from atmos.internal import FULL_PHYSICS, Medium, atmosphere_tables

QUADRATURES = atmos.QUADRATURES
SCATTERINGS = atmos.SCATTERINGS


def one_ray(atmosphere, origin, direction, sun, **options):
    """Radiance and transmittance of one ray as float64 NumPy arrays."""
    radiance, transmittance = atmos.render_rays(atmosphere, np.asarray(origin)[None], np.asarray(direction)[None],
                                                sun, return_transmittance=True, **options)
    return np.asarray(radiance[0], np.float64), np.asarray(transmittance[0], np.float64)


def airless(**overrides):
    """Earth with no scattering at all (K_R = K_M = 0)."""
    return atmos.preset("earth", K_R=0.0, K_M=0.0, **overrides)


GROUND = np.array([0.0, 0.0, 6360.0 + 1e-3])


# -- absorption ------------------------------------------------------------------------------


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_ozone_column_of_a_vertical_ray_is_the_tent_area(x64, quadrature):
    """Looking straight up from the ground through an ozone-only atmosphere, the transmittance
    is exp(−4π K_O · w_O): the tent profile's column is its area, one half-width."""
    K_O = np.array([1e-4, 3e-4, 2e-5])
    atm = airless(K_O=K_O, ozone_height=25.0, ozone_half_width=15.0)
    _, transmittance = one_ray(atm, GROUND, [0.0, 0.0, 1.0], unit([0, 0.3, 1]), quadrature=quadrature,
                               view_steps=256 if quadrature == "midpoint" else 16)
    expected = np.exp(-4 * math.pi * K_O * 15.0)
    # gauss: the view density lengths come from 4-point rules between its 16 nodes, and the
    # tent's kinks fall inside them (3e-5); midpoint: 256 cells, second order (1e-6).
    np.testing.assert_allclose(transmittance, expected, rtol=1e-4 if quadrature == "gauss" else 1e-5)


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_ozone_line_depth_along_a_slant_ray(x64, quadrature):
    """Along a slant ray the ozone column matches a 20 000-point midpoint sum of the tent
    profile (either scheme converged: the tent's kinks are sampled, not resolved, along view rays)."""
    K_O = np.array([1e-4, 3e-4, 2e-5])
    atm = airless(K_O=K_O)
    direction = unit([0.0, 1.0, 0.15])
    b, c = GROUND @ direction, GROUND @ GROUND - 6420.0**2
    t_out = -b + math.sqrt(b * b - c)
    t = (np.arange(20000) + 0.5) / 20000 * t_out
    h = np.linalg.norm(GROUND + t[:, None] * direction, axis=1) - 6360.0
    column = np.sum(np.maximum(1 - np.abs(h - 25.0) / 15.0, 0.0)) * t_out / 20000
    _, transmittance = one_ray(atm, GROUND, direction, unit([0, 0.3, 1]), quadrature=quadrature,
                               view_steps=512 if quadrature == "midpoint" else 128, sun_steps=8)
    np.testing.assert_allclose(transmittance, np.exp(-4 * math.pi * K_O * column), rtol=2e-5)


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_mie_absorption_adds_to_extinction_only(x64, quadrature):
    """K_MA dims the transmittance by exp(−4π K_MA D_M) (D_M the Mie column, H_M(1 − e^{−60/H_M})
    straight up) and, in an optically thin atmosphere, leaves the in-scattered light's
    scattering strength alone."""
    atm = atmos.preset("earth", K_R=0.0)
    absorbing = atm.replace(K_MA=float(atm.K_M))
    steps = 1024 if quadrature == "midpoint" else 64
    _, t0 = one_ray(atm, GROUND, [0.0, 0.0, 1.0], unit([0, 0.3, 1]), quadrature=quadrature, view_steps=steps)
    _, t1 = one_ray(absorbing, GROUND, [0.0, 0.0, 1.0], unit([0, 0.3, 1]), quadrature=quadrature, view_steps=steps)
    column = 1.2 * (1 - math.exp(-60.0 / 1.2))
    np.testing.assert_allclose(t1 / t0, np.exp(-4 * math.pi * float(atm.K_M) * column), rtol=1e-5)


# -- the lit ground ---------------------------------------------------------------------------


@pytest.mark.parametrize("scattering", SCATTERINGS)
@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_airless_lambertian_ground(x64, quadrature, scattering):
    """With no air, the ground seen from anywhere is I_e + (a/π) I_s cos θ_s exactly, and
    nothing is added by multiple scattering (the sky is black)."""
    a, I_e = np.array([0.1, 0.5, 0.9]), np.array([0.01, 0.02, 0.03])
    atm = airless(surface_albedo=a, surface_color=I_e)
    sun = unit([0.3, 0.0, 1.0])
    origin = np.array([0.0, 0.0, 7000.0])
    radiance, _ = one_ray(atm, origin, [0.0, 0.0, -1.0], sun, quadrature=quadrature, scattering=scattering)
    np.testing.assert_allclose(radiance, I_e + a / math.pi * 20.0 * sun[2], rtol=1e-12)


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_night_ground_reflects_no_sunlight(x64, quadrature):
    """A ground point with the sun below its horizon reflects no direct sunlight."""
    atm = airless(surface_albedo=0.5)
    radiance, _ = one_ray(atm, [0.0, 0.0, 7000.0], [0.0, 0.0, -1.0], unit([0.0, 0.0, -1.0]), quadrature=quadrature)
    np.testing.assert_array_equal(radiance, 0.0)


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_sunlit_ground_through_air_is_dimmed_by_both_paths(x64, quadrature):
    """Through a purely absorbing atmosphere (ozone only) the sunlit ground is dimmed by the
    sun path's and the view path's transmittance: (a/π) I_s cos θ_s T_sun T_view."""
    K_O = np.array([1e-4, 3e-4, 2e-5])
    atm = airless(K_O=K_O, surface_albedo=0.3)
    sun = unit([0.0, 0.0, 1.0])
    radiance, _ = one_ray(atm, [0.0, 0.0, 7000.0], [0.0, 0.0, -1.0], sun, quadrature=quadrature,
                          view_steps=256, sun_steps=256)
    T = np.exp(-4 * math.pi * K_O * 15.0)  # one vertical tent column each way
    np.testing.assert_allclose(radiance, 0.3 / math.pi * 20.0 * T * T, rtol=1e-5)


# -- the static switches ------------------------------------------------------------------------


@pytest.mark.parametrize("quadrature", QUADRATURES)
@pytest.mark.parametrize("name", ["space_limb", "ground_horizon", "ground_down", "terminator"])
def test_switched_off_terms_change_nothing(x64, name, quadrature):
    """An atmosphere without absorption and with a black ground renders the same with every
    optional term integrated (its zeros add nothing): the switches only save work."""
    from atmos.internal import integrate_ray

    atm = atmos.preset("earth", surface_color=[0.1, 0.2, 0.3])
    medium = Medium.of(atm, jnp.float64)
    assert medium.physics == (False, False, False, False)
    o, d, s = (jnp.asarray(x) for x in ray_catalogue(atm)[name])
    lean = integrate_ray(medium, o, d, s, 16, 8, quadrature)
    full = integrate_ray(Medium(medium.values, FULL_PHYSICS), o, d, s, 16, 8, quadrature)
    for x, y in zip(lean, full):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-13, atol=1e-300)


def test_medium_of_an_atmosphere_switches_on_the_terms_it_needs():
    """Medium.of switches on absorption and the lit ground where the atmosphere's values, a
    trace or a fit's free names need them; concrete values stay NumPy arrays of the asked
    precision (what keeps traced renders bit for bit), traced ones traced; replace keeps the
    physics and knows only schema keys."""
    earth, full = atmos.preset("earth"), atmos.preset("earth_full")
    assert Medium.of(earth).physics == (False, False, False, False)
    assert Medium.of(full).physics == (True, True, False, False)
    assert Medium.of(earth, free=("K_O", "g")).physics == (True, False, False, False)
    assert Medium.of(earth, free=("surface_albedo",)).physics == (False, True, False, False)
    assert Medium.of(earth, free=("angstrom_exponent",)).physics == (False, False, True, False)
    assert Medium.of(earth.replace(g2_weight=0.1)).physics == (False, False, False, True)
    medium = Medium.of(earth, jnp.float32)
    assert set(medium.values) == set(atmos.PARAMETER_KEYS)
    assert all(isinstance(v, np.ndarray) and v.dtype == np.float32 for v in medium.values.values())

    @jax.jit
    def traced(k):
        m = Medium.of(earth.replace(K_MA=k), jnp.float32)
        assert m.physics == (True, False, False, False) and isinstance(m["K_MA"], jax.core.Tracer)
        assert isinstance(m["K_M"], np.ndarray)
        return m.beta_M_extinction

    np.testing.assert_allclose(traced(1e-3), 4 * np.pi * (float(earth.K_M) + 1e-3), rtol=1e-6)
    changed = medium.replace(H_R=jnp.float32(2.0))
    assert changed.physics == medium.physics and float(changed.H_R) == 2.0 and float(medium.H_R) == 8.0
    with pytest.raises(atmos.ParameterError, match="h_r: is not a parameter"):
        medium.replace(h_r=1.0)


# -- multiple scattering ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def earth_full_tables():
    with jax.enable_x64(True):
        atm = atmos.preset("earth_full")
        yield atm, atmosphere_tables(Medium.of(atm))


def test_tables_are_finite_and_non_negative(earth_full_tables):
    """Every table texel is finite, optical depths and irradiance are ≥ 0, and the mean moment
    Ψ₀₀ (the light arriving from all directions) is ≥ 0."""
    _, tables = earth_full_tables
    assert tree_isfinite(tables)
    assert np.all(np.asarray(tables.transmittance) >= 0) and np.all(np.asarray(tables.irradiance) >= 0)
    assert np.all(np.asarray(tables.multiple)[:, :, 0] >= 0)


def test_mie_moments_of_the_phase_function(earth_full_tables):
    """λ₀ = 1 (the phase function is normalised) and λ₁ is the mean cosine, which for the
    Cornette–Shanks function is 3g(4 + g²)/(5(2 + g²)) (a closed form)."""
    atm, tables = earth_full_tables
    g = float(atm.g)
    lam = np.asarray(tables.mie_moments)
    assert lam[0] == pytest.approx(1.0, rel=1e-9)
    assert lam[1] == pytest.approx(3 * g * (4 + g * g) / (5 * (2 + g * g)), rel=1e-6)


@pytest.mark.parametrize("quadrature", QUADRATURES)
@pytest.mark.parametrize("name", list(ray_catalogue()))
def test_multiple_adds_light_and_keeps_transmittance(x64, name, quadrature):
    """Orders ≥ 2 only add light (multiple ≥ single) and do not change what is seen through
    the atmosphere (the transmittance)."""
    atm = atmos.preset("earth_full")
    o, d, s = ray_catalogue(atm)[name]
    single, t_single = one_ray(atm, o, d, s, quadrature=quadrature)
    multiple, t_multiple = one_ray(atm, o, d, s, quadrature=quadrature, scattering="multiple")
    assert np.all(multiple >= single * (1 - 1e-12))
    np.testing.assert_array_equal(t_single, t_multiple)


@pytest.mark.slow
def test_multiple_jacobian_finite_everywhere():
    """Derivatives of the multiple-scattering radiance (tables included) w.r.t. every
    parameter are finite on misses, tangents, shadow and the ground, in float32 (float64:
    the central-difference test below). One program for the whole ray catalogue: vmap over
    the rays batches their view marches, while the tables' Jacobian, which depends on the
    atmosphere alone, is built once (not once per ray)."""
    with jax.enable_x64(False):
        atm = atmos.preset("earth_full")
        cases = ray_catalogue(atm)
        o, d, s = (jnp.asarray(np.stack([case[i] for case in cases.values()]), jnp.float32) for i in range(3))

        def jacobian(o, d, s):
            return jax.jacfwd(lambda a: atmos.render_rays(a, o[None], d[None], s, scattering="multiple"))(atm)

        jac = jax.vmap(jacobian)(o, d, s)
        finite = [(jax.tree_util.keystr(path), np.isfinite(np.asarray(leaf)).reshape(len(cases), -1).all(axis=1))
                  for path, leaf in jax.tree_util.tree_flatten_with_path(jac)[0]]
        bad = {name: [key for key, ok in finite if not ok[i]] for i, name in enumerate(cases)}
        assert not any(bad.values()), {name: keys for name, keys in bad.items() if keys}


def multiple_part(atmosphere, ray):
    """The multiple-scattering part alone (multiple − single) of one ray's radiance."""
    o, d, s = ray
    return (atmos.render_rays(atmosphere, o[None], d[None], s, scattering="multiple")
            - atmos.render_rays(atmosphere, o[None], d[None], s))[0]


#: The parameters whose derivatives the central differences check (a scalar or one RGB component each).
DIFFERENTIATED = ("K_R", "K_M", "g", "H_R", "H_M", "K_O", "surface_albedo")


@pytest.fixture(scope="module")
def multiple_part_jacobian():
    """earth_full, its ground_horizon ray and jacfwd of the multiple-scattering part w.r.t.
    the parameters of :data:`DIFFERENTIATED` (float64): one forward-mode pass serves every
    key of the test below (the tables' derivative carries 11 tangents, not all 28 components of
    the atmosphere)."""
    with jax.enable_x64(True):
        atm = atmos.preset("earth_full")
        ray = ray_catalogue(atm)["ground_horizon"]
        values = {key: jnp.asarray(getattr(atm, key), jnp.float64) for key in DIFFERENTIATED}
        jacobian = jax.jacfwd(lambda v: multiple_part(atm.replace(**v), ray))(values)
    return atm, ray, jacobian


@pytest.mark.slow
@pytest.mark.parametrize("key", DIFFERENTIATED)
def test_multiple_jacobian_matches_central_differences(x64, multiple_part_jacobian, key):
    """jacfwd through the tables and the view march agrees with central differences of the
    multiple-scattering part alone (no stop_gradient anywhere: the tables' dependence on
    the parameters is in the derivative)."""
    atm, ray, jacobian = multiple_part_jacobian

    def ms(a):
        return multiple_part(a, ray)

    exact = np.asarray(jacobian[key])
    value = np.asarray(getattr(atm, key), np.float64)
    k = 1 if value.shape else None  # one component of an RGB parameter
    step = 1e-4 * abs(float(value.flat[k or 0]))
    shifted = []
    for m in (1, -1):
        v = value.copy()
        v.flat[k or 0] += m * step
        shifted.append(np.asarray(ms(atm.replace(**{key: v}))))
    fd = (shifted[0] - shifted[1]) / (2 * step)
    exact = exact if k is None else exact[:, k]
    np.testing.assert_allclose(exact, fd, rtol=2e-4, atol=1e-6 * np.max(np.abs(fd)))


def test_multiple_against_the_reference(x64):
    """On ground views of earth at mid-morning the fast method's total radiance is within 3%
    (median 1.5%) of the brute-force reference (coarse), where single scattering alone is
    ~25% low: the regression test of benchmarks/multiple_scattering.py's accuracy table."""
    rng = np.random.default_rng(3)
    n = 6
    el = np.radians(rng.uniform(5.0, 60.0, n))
    az = rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    o = np.tile([0.0, 0.0, 6360.002], (n, 1))
    sun = np.array([0.4, 0.6, 0.7])
    atm = atmos.preset("earth")
    ref = np.asarray(atmos.reference.radiance_by_order(atm, o, d, sun, resolution="coarse")).sum(axis=1)
    fast = np.asarray(atmos.render_rays(atm, o, d, sun, scattering="multiple", quadrature="gauss", view_steps=32,
                                        sun_steps=16))
    single = np.asarray(atmos.render_rays(atm, o, d, sun, quadrature="gauss", view_steps=32, sun_steps=16))
    err = np.abs(fast - ref).max(axis=1) / ref.max(axis=1)
    assert np.median(np.abs(single - ref).max(axis=1) / ref.max(axis=1)) > 0.15
    assert np.median(err) < 0.015 and np.max(err) < 0.03, err


def dusty_planet():
    """Issue 23's dusty Mars-like planet: half its light scattered more than once, by dust of
    g = 0.6 over 11 km (vertical Mie depth 0.28), no absorption, a black ground."""
    return atmos.preset("earth").replace(planet_radius=3390.0, atmosphere_radius=3490.0, H_R=11.0, H_M=11.0, K_M=2e-3,
                                         K_R=1e-5, g=0.6)


def errors_against_the_reference(atmosphere, origins, directions, sun):
    """``error(**render_rays_options)``: per ray, the largest channel's |fast − reference| over the
    reference's brightest channel, ``scattering="multiple"`` gauss 32×16 against the coarse
    brute-force reference (computed once)."""
    ref = np.asarray(atmos.reference.radiance_by_order(atmosphere, origins, directions, sun,
                                                       resolution="coarse")).sum(axis=1)

    def error(**tables):
        fast = np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, scattering="multiple",
                                            quadrature="gauss", view_steps=32, sun_steps=16, **tables))
        return np.abs(fast - ref).max(axis=1) / ref.max(axis=1)

    return error


def test_dusty_planet_against_the_reference(x64):
    """On the ground of issue 23's dusty Mars-like planet (half its light scattered more than
    once, by dust of g = 0.6 over 11 km) the default tables are within 1.5% median and 3% max of
    the brute-force reference (measured 0.3% / 0.6%), where Hillaire's one order at degree 2 (the
    real-time tables, REALTIME_TABLE_SIZES) is off by more than 3% median (measured 5%): the
    regression test of the degree-6 second order and the explicit orders 3–5."""
    from atmos.internal import REALTIME_TABLE_SIZES, Medium, scattering_tables

    rng = np.random.default_rng(5)
    n = 6
    el = np.radians(rng.uniform(5.0, 60.0, n))
    az = rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    mars = dusty_planet()
    error = errors_against_the_reference(mars, np.tile([0.0, 0.0, 3390.002], (n, 1)), d, np.array([0.4, 0.6, 0.7]))
    default = error()
    realtime = error(tables=scattering_tables(Medium.of(mars), REALTIME_TABLE_SIZES))
    print(f"dusty planet: default median {np.median(default):.4f} max {default.max():.4f}; "
          f"real-time median {np.median(realtime):.4f}")
    assert np.median(default) < 0.015 and default.max() < 0.03, default
    assert np.median(realtime) > 0.03, realtime


def test_dusty_planet_from_space_in_and_out_of_its_shadow(x64):
    """Seen from space, issue 23's dusty planet a little past its terminator (the sun 3–9°
    below the horizon at the ground) is lit only by a narrow band of sunlit dust near its
    horizon: there the default tables (degree 6) are within 7% of the brute-force reference
    (measured 4.6% and 5.3%; the coarse reference's own error there is ~2%) where the second
    order at degree 4, the previous defaults, was 18% off; on its day side they are within 1.5%
    (measured 0.2% and 0.8%) where those defaults' orders ≥ 3 at degree 2 left 3.9–4.4%."""
    from atmos._integrator._multiple import HigherOrders
    from atmos.internal import TableSizes, scattering_tables

    mars = dusty_planet()
    # Rays of benchmarks/multiple_scattering.py's "mars_dusty_space" view type: two past the
    # terminator, two in daylight.
    d = np.array([[-0.24792671, -0.05259053, -0.96735036], [-0.11691046, -0.25123313, -0.96084023],
                  [0.14493653, 0.11950905, -0.98219705], [0.24338254, -0.03763647, -0.96919984]])
    error = errors_against_the_reference(mars, np.tile([0.0, 0.0, 3.0 * 3390.0], (4, 1)), d, np.array([1.0, 0.3, 0.5]))
    default = error()
    previous = TableSizes(multiple=(32, 32), steps=12, degree=4, orders=3,
                          higher=HigherOrders(texels=(16, 32), degree=2, steps=12))
    before = error(tables=scattering_tables(Medium.of(mars), previous))
    print(f"dusty planet from space: default {np.round(default, 4)}, previous defaults {np.round(before, 4)}")
    assert default[:2].max() < 0.07 and default[2:].max() < 0.015, default
    assert before[0] > 0.12 and before[2:].min() > 0.03, before
