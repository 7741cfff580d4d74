"""The brute-force multiple-scattering reference (atmos.reference) against atmos's single
scattering, closed forms and its own refinement.

Each test says in one sentence what it checks and how it could fail. All share one small
resolution (:data:`SMALL`) and one number of rays, so JAX compiles each of the reference's
functions once for the whole module (compiling is most of the cost); only the convergence
test adds a second, finer set. "fine"'s own error is measured in atmos/reference.py's
docstring, not here.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from conftest import unit

import atmos
import atmos.reference as reference

R_P = 6360.0


def views(R_p=R_P):
    """(origins, directions, sun) covering space, ground-at-noon, ground-down and twilight views."""
    ground = [0.0, 0.0, R_p + 0.5]
    rays = [
        (ground, unit([0.0, 0.6, 0.8])),  # sky, sun high
        (ground, unit([0.0, 1.0, 0.05])),  # sky near the horizon
        (ground, unit([0.0, 0.5, -0.5])),  # down at the ground from 500 m
        ([0.0, 0.0, 3 * R_p], unit([0.05, 0.02, -1.0])),  # from space to the ground
        ([0.0, -3 * R_p, R_p + 20.0], unit([0.0, 1.0, 0.0])),  # from space through the limb
    ]
    origins = np.array([o for o, _ in rays], dtype=np.float64)
    directions = np.array([d for _, d in rays])
    return origins, directions


#: The resolution of every test but the convergence one: coarser than "coarse" (which is
#: converged to a fraction of a percent) but enough for the identities below, which hold on
#: any grid.
SMALL = dict(radii=8, sun_angles=32, sky_nodes=6, ground_nodes=4, azimuths=8, s_zeniths=12, s_azimuths=7,
             grid_panels=2, view_panels=8, sun_panels=6, table=(64, 256))

NOON = unit([0.0, 0.3, 1.0])
TWILIGHT = unit([0.0, 1.0, -0.06])  # the sun 3.4° below the horizon of the ground views


@pytest.mark.parametrize("sun", [NOON, TWILIGHT], ids=["noon", "twilight"])
def test_orders_0_and_1_are_atmos_single_scattering(sun):
    """Orders 0 + 1 of earth_full with a black ground equal atmos.render_rays (float64, gauss
    64×16, within 2e-5 of 256×64 here; the ozone tent's kinks are the slowest part): fails if
    the reference's extinction, absorption, phase, shadow or sun transmittance differ from the
    single-scattering contract."""
    atm = atmos.preset("earth_full", surface_albedo=[0.0, 0.0, 0.0], surface_color=[0.1, 0.2, 0.3])
    assert_orders_0_and_1_are_render_rays(atm, sun)


def assert_orders_0_and_1_are_render_rays(atm, sun):
    """The reference's orders 0 + 1 on :func:`views` equal ``atmos.render_rays`` of ``atm``
    (float64, gauss 64×16) to 1e-4, one channel per wavelength."""
    origins, directions = views()
    with jax.enable_x64(True):
        expected = np.asarray(atmos.render_rays(atm, origins, directions, sun, view_steps=64, sun_steps=16,
                                                quadrature="gauss"))
    got = reference.radiance_by_order(atm, origins, directions, sun, orders=1, resolution=SMALL)
    assert got.shape == (len(origins), 2, np.size(atm.wavelengths))
    np.testing.assert_allclose(got.sum(axis=1), expected, rtol=1e-4, atol=1e-9 * float(np.max(expected)))


def test_optically_thin_orders_scale_as_powers_of_the_scattering():
    """Halving K_R and K_M of a thin (τ ~ 1e-4), non-absorbing atmosphere halves order 1 and
    quarters order 2 (to O(τ)): fails if J of order 2 is not linear in σ times L_1."""
    thin = atmos.preset("earth", K_R=1e-3 * float(atmos.preset("earth").K_R), K_M=1e-3 * float(atmos.preset("earth").K_M),
                        surface_albedo=[0.0, 0.0, 0.0])
    half = thin.replace(K_R=0.5 * float(thin.K_R), K_M=0.5 * float(thin.K_M))
    origins, directions = views()
    full_orders = reference.radiance_by_order(thin, origins, directions, NOON, orders=2, resolution=SMALL)
    half_orders = reference.radiance_by_order(half, origins, directions, NOON, orders=2, resolution=SMALL)
    np.testing.assert_allclose(half_orders[:, 1] / full_orders[:, 1], 0.5, rtol=2e-3)
    np.testing.assert_allclose(half_orders[:, 2] / full_orders[:, 2], 0.25, rtol=2e-3)


def test_no_scattering_leaves_only_the_sunlit_ground():
    """Without scattering (K_R = K_M = 0, no air at all) the ground looked at from 500 m has order 1
    = (a/π) I_s max(n·s, 0) exactly and nothing else, and the sky is black: fails if the ground's
    direct lighting, its cosine or the order bookkeeping is wrong."""
    albedo = np.array([0.2, 0.5, 0.8])
    atm = atmos.preset("earth", K_R=0.0, K_M=0.0, surface_albedo=albedo, surface_color=[0.01, 0.02, 0.03])
    origins, directions = views()
    got = reference.radiance_by_order(atm, origins, directions, NOON, orders=3, resolution=SMALL)
    R_p = float(atm.planet_radius)
    hits = [2, 3]
    for i in hits:
        b = origins[i] @ directions[i]
        t = -b - math.sqrt(b * b - (origins[i] @ origins[i] - R_p**2))
        normal = unit(origins[i] + t * directions[i])
        expected = albedo / math.pi * np.asarray(atm.sun_intensity) * max(float(normal @ NOON), 0.0)
        np.testing.assert_allclose(got[i, 1], expected, rtol=1e-12)
        np.testing.assert_allclose(got[i, 0], atm.surface_color, rtol=1e-12)
    sky = [i for i in range(len(origins)) if i not in hits]
    assert np.all(got[sky] == 0.0)
    assert np.all(got[:, 2:] == 0.0)


def test_absorbing_air_without_scattering_lights_nothing_twice():
    """With absorbing but non-scattering air (K_R = K_M = 0, K_MA, K_O > 0) every order ≥ 2 and all
    of the sky vanish, and the ground of order 1 is dimmed below its airless value: fails if
    absorption scatters or the ground is lit by itself."""
    atm = atmos.preset("earth_full", K_R=0.0, K_M=0.0, surface_albedo=[0.3, 0.3, 0.3])
    origins, directions = views()
    got = reference.radiance_by_order(atm, origins, directions, NOON, orders=3, resolution=SMALL)
    airless = reference.radiance_by_order(atm.replace(K_MA=0.0, K_O=[0.0, 0.0, 0.0]), origins, directions, NOON,
                                          orders=1, resolution=SMALL)
    assert np.all(got[:, 2:] == 0.0)
    assert np.all(got[[0, 1, 4], 1] == 0.0)
    assert np.all(got[[2, 3], 1] < airless[[2, 3], 1])
    assert np.all(got[[2, 3], 1] > 0.5 * airless[[2, 3], 1])


def test_white_atmosphere_orders_decrease_geometrically():
    """A non-absorbing atmosphere over a white (albedo 1) ground has positive orders that decrease
    over every two orders (air and ground alternate, so single steps may grow on ground views)
    towards a steady ratio below 1: fails if the discrete operator gains energy."""
    atm = atmos.preset("earth", surface_albedo=[1.0, 1.0, 1.0])
    origins, directions = views()
    got = reference.radiance_by_order(atm, origins, directions, NOON, orders=7, resolution=SMALL, tail=False)
    assert np.all(got[:, 1:] > 0.0)
    two_step = got[:, 4:] / got[:, 2:-2]
    assert np.all(two_step < 1.0)
    assert np.all(two_step[:, 1:] < 0.5)
    # The last two-step ratios agree to 30% (red, where air and ground alternate most, is slowest).
    np.testing.assert_allclose(two_step[:, -1], two_step[:, -2], rtol=0.3)


#: SMALL with twice the sun zenith angles and 1.5 times the radii, the grid directions that
#: matter most (twilight's field falls by orders of magnitude within a few degrees of θ_s).
FINER = dict(SMALL, sun_angles=64, radii=12)


@pytest.mark.parametrize("sun, total_tol, ms_tol", [(NOON, 1e-2, 3e-2), (TWILIGHT, 5e-2, 1e-1)],
                         ids=["noon", "twilight"])
def test_refining_the_grid_changes_little(sun, total_tol, ms_tol):
    """SMALL and a grid finer in θ_s and r give the same total radiance of Earth-like views to
    total_tol and the same multiple-scattering part to ms_tol, at noon and at twilight (measured,
    worst ray: 0.5% / 1.2% and 3.9% / 7.1%): fails if those grids are under-resolved or interpolated
    inconsistently (linear interpolation of the field in θ_s, as before log-radiance,
    overestimated twilight's orders ≥ 2 by 2.5× on "coarse")."""
    atm = atmos.preset("earth_full")
    origins, directions = views()
    small = reference.radiance_by_order(atm, origins, directions, sun, orders=5, resolution=SMALL)
    finer = reference.radiance_by_order(atm, origins, directions, sun, orders=5, resolution=FINER)
    np.testing.assert_allclose(small.sum(axis=1), finer.sum(axis=1), rtol=total_tol)
    np.testing.assert_allclose(small[:, 2:].sum(axis=1), finer[:, 2:].sum(axis=1), rtol=ms_tol)


def test_grid_fields_are_interpolated_exactly_when_exponential():
    """Between grid nodes an exponentially falling field (as across the terminator) is
    interpolated to 1e-6 where it is far above the log offset, and a field with exact zeros
    stays finite and non-negative: fails if interpolation is linear in the field (up to 12% off here)
    or the log offset is lost (the field here spans a factor 150)."""
    with jax.enable_x64(True):
        grid = jax.numpy.linspace(1.5, 2.0, 6)
        field = jax.numpy.exp(-10.0 * grid)[:, None] * jax.numpy.asarray([1.0, 2.0, 3.0])
        x = jax.numpy.asarray([1.53, 1.77, 1.99])
        got = reference._from_log(reference._interp_1d(*(reference._to_log(field)[0], grid, x)),
                                  reference._to_log(field)[1])
        np.testing.assert_allclose(np.asarray(got), np.exp(-10.0 * np.asarray(x))[:, None] * [1.0, 2.0, 3.0],
                                   rtol=1e-6)
        zeros = field.at[3:].set(0.0)
        log_zeros, offset = reference._to_log(zeros)
        got = np.asarray(reference._from_log(reference._interp_1d(log_zeros, grid, x), offset))
        assert np.all(np.isfinite(got)) and np.all(got >= 0.0) and got[2].max() < 1e-9 * float(zeros.max())


def test_orders_0_and_1_of_a_spectral_two_lobe_aerosol_are_atmos_single_scattering():
    """Orders 0 + 1 of a 5-wavelength atmosphere whose aerosol follows Ångström's law (α = 1.3, with Mie absorption)
    and has a second, backward phase lobe equal atmos.render_rays: fails if either side scales the Mie scattering or
    extinction with wavelength differently, or mixes the lobes otherwise."""
    atm = atmos.preset("earth", wavelengths=[0.40, 0.47, 0.55, 0.63, 0.70], K_MA=1e-4, K_O=2e-5, surface_color=0.1,
                       angstrom_exponent=1.3, g2=-0.4, g2_weight=0.25)
    assert_orders_0_and_1_are_render_rays(atm, NOON)
