"""Robustness: property-based fuzzing of the renderer over valid scenes, deterministic output,
and fits that fail as data, never as NaN.

Each test says in one sentence which promise it checks.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import fuzz_examples, tree_isfinite
from hypothesis import example, given, settings
from hypothesis import strategies as st

import atmos
import fitting
from atmos._integrator import FULL_PHYSICS, Medium, integrate_ray

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
FIVE = ("K_R", "K_M", "g", "H_R", "H_M")

# -- property-based fuzzing of the integrator -------------------------------------------------


def unit_vector(theta: float, phi: float) -> np.ndarray:
    """A unit vector from spherical angles (theta from +z, phi about z)."""
    return np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])


angles = st.tuples(st.floats(0.0, math.pi), st.floats(-math.pi, math.pi))

#: A valid atmosphere: log-uniform scattering constants and heights around the earth preset's,
#: any planet size, a shell from 1 km to 5 scale-heights-of-Rayleigh and more.
atmospheres = st.fixed_dictionaries({
    "planet_radius": st.floats(1.0, 1e4),
    "shell": st.floats(0.5, 500.0),
    "K_R": st.floats(-4.0, 2.0),  # log10 of the factor on the preset's value
    "K_M": st.floats(-4.0, 2.0),
    "g": st.floats(-0.99, 0.99),
    "H_R": st.floats(-1.5, 1.5),
    "H_M": st.floats(-1.5, 1.5),
})

#: Where the camera sits, as a height above the ground relative to the shell thickness: on
#: the ground (1e-6), inside the atmosphere, on its top (1) or far out in space.
heights = st.one_of(st.sampled_from([1e-6, 0.5, 1.0, 1.0 + 1e-7]), st.floats(1e-6, 50.0))


def build(spec) -> atmos.Atmosphere:
    earth = atmos.preset("earth")
    R_p = spec["planet_radius"]
    return atmos.Atmosphere(
        planet_radius=R_p,
        atmosphere_radius=R_p + spec["shell"],
        K_R=float(earth.K_R) * 10 ** spec["K_R"],
        K_M=float(earth.K_M) * 10 ** spec["K_M"],
        g=spec["g"],
        H_R=float(earth.H_R) * 10 ** spec["H_R"] * spec["shell"] / 60.0,
        H_M=float(earth.H_M) * 10 ** spec["H_M"] * spec["shell"] / 60.0,
        surface_color=[0.1, 0.2, 0.3],
    )


@functools.partial(jax.jit, static_argnames=("quadrature",))
def radiance_and_jacobian(medium, origin, direction, sun, quadrature):
    """Radiance, transmittance and the Jacobian of the radiance w.r.t. the five fit parameters."""

    def f(x):
        return integrate_ray(medium.replace(**dict(zip(FIVE, x))), origin, direction, sun, 16, 8, quadrature)

    x = jnp.stack([medium[k] for k in FIVE])
    (radiance, transmittance), jac = f(x), jax.jacfwd(lambda y: f(y)[0])(x)
    return radiance, transmittance, jac


def full_medium(atmosphere):
    """``atmosphere`` in float32 with every optional term on (as a traced atmosphere)."""
    return Medium(Medium.of(atmosphere, jnp.float32).values, FULL_PHYSICS)


def check_ray(atmosphere, origin, direction, sun):
    for quadrature in atmos.QUADRATURES:
        medium = full_medium(atmosphere)
        o, d, s = (jnp.asarray(v, jnp.float32) for v in (origin, direction, sun))
        radiance, transmittance, jac = radiance_and_jacobian(medium, o, d, s, quadrature)
        radiance, transmittance = np.asarray(radiance), np.asarray(transmittance)
        assert np.all(np.isfinite(radiance)) and np.all(radiance >= 0), (quadrature, radiance)
        assert np.all((transmittance >= 0) & (transmittance <= 1)), (quadrature, transmittance)
        assert tree_isfinite(jac), (quadrature, jac)


#: The ray hypothesis found (issue 11): a camera 1e-6 shell-thicknesses above a 32 km planet
#: (in float32 exactly on its surface) looking into the ground; its segment used to run
#: through the planet (NaN).
ON_THE_SURFACE = dict(spec={"planet_radius": 32.0, "shell": 1.0, "K_R": 0.0, "K_M": 0.0, "g": 0.76, "H_R": 0.0,
                            "H_M": 0.0},
                      height=1e-6, where=(0.0, 0.0), view=(math.acos(-0.416 / math.hypot(0.909, 0.416)), 0.0),
                      sun=(0.0, 0.0))


@settings(max_examples=fuzz_examples(150))  # deadline and health checks: the profile (conftest)
@given(spec=atmospheres, height=heights, where=angles, view=angles, sun=angles)
@example(**ON_THE_SURFACE)
def test_random_valid_scenes_give_finite_non_negative_radiance_and_finite_jacobians(spec, height, where, view, sun):
    """Any atmosphere within the bounds, any camera outside the planet, any view and sun
    direction: radiance finite and ≥ 0, transmittance in [0, 1], Jacobian finite (both
    quadratures, float32)."""
    atmosphere = build(spec)
    R_p, R_a = float(atmosphere.planet_radius), float(atmosphere.atmosphere_radius)
    origin = (R_p + height * (R_a - R_p)) * unit_vector(*where)
    check_ray(atmosphere, origin, unit_vector(*view), unit_vector(*sun))


def test_camera_on_the_surface_in_float32_looking_into_the_ground():
    """The hypothesis-found ray, deterministically: the camera rounds onto the surface in
    float32, so its segment is empty: radiance I_e, transmittance 0, finite Jacobian."""
    atmosphere = build(ON_THE_SURFACE["spec"])
    origin = (32.0 + 1e-6) * unit_vector(*ON_THE_SURFACE["where"])
    assert np.float32(origin[2]) == np.float32(32.0)
    check_ray(atmosphere, origin, unit_vector(*ON_THE_SURFACE["view"]), unit_vector(*ON_THE_SURFACE["sun"]))
    for quadrature in atmos.QUADRATURES:
        medium = full_medium(atmosphere)
        o, d, s = (jnp.asarray(v, jnp.float32) for v in (origin, unit_vector(*ON_THE_SURFACE["view"]), [0, 0, 1]))
        radiance, transmittance = integrate_ray(medium, o, d, s, 16, 8, quadrature)
        np.testing.assert_allclose(np.asarray(radiance), [0.1, 0.2, 0.3], rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(transmittance), 0.0)


def _log_uniform(p):
    """Values of one schema row over its whole valid range: log-uniform between its bounds
    (zero too, where valid), and the bounds themselves."""
    if p.transform == "tanh":
        return st.floats(p.lower, p.upper, exclude_min=True, exclude_max=True)
    lo = max(p.lower, 1e-30)
    exponents = st.floats(math.log10(lo), math.log10(p.upper)).map(lambda e: min(max(10.0**e, lo), p.upper))
    return st.one_of(exponents, st.sampled_from([v for v in (p.lower, p.upper) if v is not None]))


@st.composite
def any_valid_atmosphere(draw):
    values = {p.key: draw(_log_uniform(p)) for p in atmos.PARAMETERS}
    lower, upper = sorted((values["planet_radius"], values["atmosphere_radius"]))
    if lower == upper:  # both at a bound: move one off it
        lower, upper = (lower, 2 * lower) if upper < 1.0 else (upper / 2, upper)
    values["planet_radius"], values["atmosphere_radius"] = lower, upper
    return atmos.Atmosphere(**values)


@settings(max_examples=fuzz_examples(100))  # deadline and health checks: the profile (conftest)
@given(atmosphere=any_valid_atmosphere(), height=st.one_of(st.floats(1e-9, 1e6), st.sampled_from([1e-9, 1.0])),
       where=angles, view=angles, sun=angles, sun_scale=st.sampled_from([1e-300, 1e-30, 1.0, 1e39, 1e300]))
# Found by the thorough profile: a 1 m planet under a 3 km atmosphere, the camera at its top
# looking through the centre; q's rounding (~1e-6 km²) dwarfs R_p², so a lit point's altitude
# came out below −R_p and the gauss line depth took sqrt of a negative number.
@example(atmosphere=atmos.Atmosphere(planet_radius=1e-6, atmosphere_radius=3.1622776601683795, K_R=1.0, K_M=1.0, g=0.0,
                                     H_R=1.0, H_M=1.0, wavelengths=[1, 1, 1], sun_intensity=[1, 1, 1],
                                     surface_color=[1, 1, 1]),
         height=1.0, where=(math.pi, 0.0), view=(0.0, 0.0), sun=(1.0, 0.0), sun_scale=1e-300)
def test_any_valid_atmosphere_renders_finite(atmosphere, height, where, view, sun, sun_scale):
    """Over the schema's whole valid range (log-uniform, bounds included), from just above the
    ground to far out, with a sun vector of any size: radiance finite and ≥ 0, transmittance in
    [0, 1] (both quadratures, float32, through render_rays)."""
    R_p, R_a = float(atmosphere.planet_radius), float(atmosphere.atmosphere_radius)
    r = min(R_p * (1.0 + 1e-7) + height * (R_a - R_p), 0.999e12)  # within MAX_COORDINATE
    origin = r * unit_vector(*where)
    for quadrature in atmos.QUADRATURES:
        radiance, transmittance = atmos.render_rays(atmosphere, origin[None], unit_vector(*view)[None],
                                                    sun_scale * unit_vector(*sun), quadrature=quadrature,
                                                    return_transmittance=True)
        radiance, transmittance = np.asarray(radiance), np.asarray(transmittance)
        assert np.all(np.isfinite(radiance)) and np.all(radiance >= 0), (quadrature, radiance)
        assert np.all((transmittance >= 0) & (transmittance <= 1)), (quadrature, transmittance)


def multiple_radiance_and_jacobian(atmosphere, origin, direction, sun):
    """Radiance and transmittance of one ray with ``scattering="multiple"`` (float32, midpoint
    16×8) and the Jacobian of the radiance w.r.t. every field of the atmosphere (the tables'
    dependence included), from one ``jax.jacfwd``.

    Under the trace the atmosphere's optional terms (absorption, the lit ground) are all
    integrated, zero or not. (``test_multiple_jacobian_finite_everywhere``, test_multiple.py,
    differentiates the whole ray catalogue in one vmapped program instead: the two used to
    share this program, but in CI their files start side by side, so each compiled it anyway.)"""

    def radiance_with_aux(a):
        radiance, transmittance = atmos.render_rays(a, origin[None], direction[None], sun, scattering="multiple",
                                                    return_transmittance=True)
        return radiance, (radiance, transmittance)

    jacobian, (radiance, transmittance) = jax.jacfwd(radiance_with_aux, has_aux=True)(atmosphere)
    return np.asarray(radiance), np.asarray(transmittance), jacobian


@settings(max_examples=fuzz_examples(8))  # deadline and health checks: the profile (conftest)
@given(atmosphere=any_valid_atmosphere(), height=st.one_of(st.floats(1e-9, 1e6), st.sampled_from([1e-9, 1.0])),
       where=angles, view=angles, sun=angles, sun_scale=st.sampled_from([1e-300, 1.0, 1e300]))
# The 1 m planet under a 3 km atmosphere of test_any_valid_atmosphere_renders_finite, from
# the top through the centre: the tables' heights and sun angles span a shell 3000× the
# planet, where rounding of q dwarfs R_p².
@example(atmosphere=atmos.Atmosphere(planet_radius=1e-6, atmosphere_radius=3.1622776601683795, K_R=1.0, K_M=1.0, g=0.0,
                                     H_R=1.0, H_M=1.0, wavelengths=[1, 1, 1], sun_intensity=[1, 1, 1],
                                     surface_color=[1, 1, 1]),
         height=1.0, where=(math.pi, 0.0), view=(0.0, 0.0), sun=(1.0, 0.0), sun_scale=1e-300)
def test_any_valid_atmosphere_renders_finite_with_multiple_scattering(atmosphere, height, where, view, sun,
                                                                     sun_scale):
    """Over the schema's whole valid range (absorption, ozone and the ground's albedo
    included), from just above the ground to far out: ``scattering="multiple"`` gives
    radiance finite and ≥ 0, transmittance in [0, 1] and a finite Jacobian w.r.t. every
    parameter (tables included; float32). Fails where the tables' precomputation (its
    height and sun-angle grids, 1 − f_ms, the ground's irradiance) or their lookup divides
    by zero, overflows or takes the square root of a rounding-negative number."""
    R_p, R_a = float(atmosphere.planet_radius), float(atmosphere.atmosphere_radius)
    r = min(R_p * (1.0 + 1e-7) + height * (R_a - R_p), 0.999e12)  # within MAX_COORDINATE
    radiance, transmittance, jacobian = multiple_radiance_and_jacobian(
        atmosphere, r * unit_vector(*where), unit_vector(*view), sun_scale * unit_vector(*sun))
    assert np.all(np.isfinite(radiance)) and np.all(radiance >= 0), radiance
    assert np.all((transmittance >= 0) & (transmittance <= 1)), transmittance
    assert tree_isfinite(jacobian), [p.key for p in atmos.PARAMETERS if not tree_isfinite(getattr(jacobian, p.key))]


@settings(max_examples=fuzz_examples(60))  # deadline and health checks: the profile (conftest)
@given(spec=atmospheres, sphere=st.sampled_from(["planet", "atmosphere"]), distance=st.floats(1.0, 10.0),
       sun=angles)
@example(spec={"planet_radius": 6360.0, "shell": 60.0, "K_R": 0.0, "K_M": 0.0, "g": 0.76, "H_R": 0.0, "H_M": 0.0},
         sphere="planet", distance=3.0, sun=(math.pi / 2, 0.0))
def test_rays_tangent_to_either_sphere(spec, sphere, distance, sun):
    """A ray whose closest approach is exactly the planet's or the atmosphere's radius (the
    discriminant is zero up to rounding) stays finite, with finite derivatives."""
    atmosphere = build(spec)
    radius = float(getattr(atmosphere, f"{sphere}_radius"))
    R_a = float(atmosphere.atmosphere_radius)
    origin = np.array([-distance * R_a, 0.0, radius])
    check_ray(atmosphere, origin, np.array([1.0, 0.0, 0.0]), unit_vector(*sun))


@settings(max_examples=fuzz_examples(60))  # deadline and health checks: the profile (conftest)
@given(spec=atmospheres, along=st.floats(-3.0, 3.0), height=st.floats(0.0, 1.0), tilt=st.floats(-0.5, 0.5))
def test_samples_on_the_shadow_boundary(spec, along, height, tilt):
    """Rays that run along or across the shadow cylinder |x|² − (x·s)² = R_p² on the night side
    (the sun along +x, the ray in the plane z = R_p + a height inside the shell)."""
    atmosphere = build(spec)
    R_p, R_a = float(atmosphere.planet_radius), float(atmosphere.atmosphere_radius)
    z = R_p + height * (R_a - R_p) * 0.999
    origin = np.array([-along * R_p - 2 * R_a, 0.0, z])
    direction = np.array([1.0, tilt, 0.0]) / math.hypot(1.0, tilt)
    check_ray(atmosphere, origin, direction, np.array([1.0, 0.0, 0.0]))


# -- deterministic output ---------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".exr", ".png"])
def test_the_same_render_gives_bit_identical_files(tmp_path, suffix):
    """Rendering one scene twice, more than a second apart (the image's tiles dealt out to
    several CPU devices), writes byte-identical files: no time stamp in the header (a
    randomised run found OpenImageIO's DateTime making two EXRs differ)."""
    import time

    from atmos._app._cli import main

    scene = atmos.example_scene("space", width=96, height=54)
    scene.to_json(tmp_path / "scene.json")
    for name in ("a", "b"):
        assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / (name + suffix))]) == 0
        time.sleep(1.1)
    assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes()


# -- fits that fail as data -------------------------------------------------------------------


def small_scene(size=16):
    scene = atmos.load_scene(DATA / "sunset_ground.scene.json")
    return scene.replace(camera=scene.camera.resized(size, size))


@pytest.mark.parametrize("kind", ["zeros", "constant", "noise"])
def test_degenerate_targets_give_finite_results(kind):
    """All-zero, constant and pure-noise targets: the fit ends (converged or not) with finite
    parameters and uncertainties that are finite or reported as such, never NaN parameters."""
    scene = small_scene()
    rng = np.random.default_rng(0)
    shape = (scene.camera.height, scene.camera.width, 3)
    target = {"zeros": np.zeros(shape), "constant": np.full(shape, 0.3),
              "noise": np.abs(rng.normal(0.1, 0.05, shape))}[kind]
    result = fitting.fit(target, scene.camera, scene.sun_direction, scene.atmosphere, max_steps=30)
    values = np.asarray([float(getattr(result.atmosphere, k)) for k in FIVE])
    assert np.all(np.isfinite(values)) and np.isfinite(result.loss)
    assert isinstance(result.success, bool) and (result.success or result.message)


@pytest.mark.parametrize(("start", "bounds"), [
    ({"g": 0.9989}, {"g": (-0.99895, 0.99895)}), ({"g": -0.9989}, {"g": (-0.99895, 0.99895)}),
    ({"K_M": 1e-9}, None), ({"H_M": 1e-3}, {"H_M": (9e-4, 60.0)}), ({"H_R": 1e3}, {"H_R": (0.1, 1001.0)}),
    ({"g": 0.9799}, None), ({"H_M": 0.2001}, None)])
def test_starts_at_the_bounds_give_finite_results(start, bounds):
    """Starts at (or next to) the bounds of the reparameterisation — the schema's default fit
    bounds, or wider ones given per fit — still end with finite parameters."""
    scene = small_scene()
    target = np.asarray(scene.render())
    result = fitting.fit(target, scene.camera, scene.sun_direction, scene.atmosphere.replace(**start), max_steps=30,
                         bounds=bounds)
    values = np.asarray([float(getattr(result.atmosphere, k)) for k in FIVE])
    assert np.all(np.isfinite(values)) and np.isfinite(result.loss)


def test_cli_reports_a_fit_that_did_not_converge_in_one_line_with_exit_code_1(tmp_path, capsys):
    """`atmos fit` that runs out of steps exits 1 (not 2, which is bad input) with one line on
    stderr, and still writes its (finite) result."""
    from atmos._app._cli import main

    fitted = tmp_path / "fitted.json"
    code = main(["fit", str(DATA / "sunset_ground.exr"), "--scene", str(DATA / "sunset_ground.scene.json"),
                 "--max-steps", "1", "-o", str(fitted), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.count("\n") == 1 and "did not converge" in err
    fitted_atmosphere = atmos.load_atmosphere(fitted)
    assert all(np.isfinite(float(getattr(fitted_atmosphere, k))) for k in FIVE)


def test_cli_fit_whose_atmosphere_no_pixel_sees_is_bad_input(tmp_path, capsys):
    """Starting a fit of an Earth-sized view from the 10 km `oneil` planet (no pixel's ray meets
    its atmosphere) is bad input: exit 2, one line naming --initial's field, no output file."""
    from atmos._app._cli import main

    fitted = tmp_path / "fitted.json"
    code = main(["fit", str(DATA / "sunset_ground.exr"), "--scene", str(DATA / "sunset_ground.scene.json"),
                 "--initial", "oneil", "-o", str(fitted), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "initial" in err
    assert not fitted.exists()
