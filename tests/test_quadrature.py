"""The quadratures as classes (:mod:`atmos._integrator._quadrature`): the registry behind the
``quadrature=`` names, each scheme's static configuration and GLSL scheme, its step limit,
and a scheme that is not in the registry plugging into the ray integral unchanged."""

from __future__ import annotations

import json
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import atmos
from atmos._integrator import (
    FULL_PHYSICS,
    MAX_GAUSS_STEPS,
    MAX_STEPS,
    QUADRATURE_SCHEMES,
    AbstractQuadrature,
    Gauss,
    Medium,
    Midpoint,
    glsl_scheme_index,
    integrate_ray,
    quadrature_scheme,
)
from atmos._integrator._ray import _integrate_with_jvp
from atmos._render import check_steps


def _medium():
    """The earth preset in float32, with every optional term on (as a traced atmosphere)."""
    return Medium(Medium.of(atmos.preset("earth"), jnp.float32).values, FULL_PHYSICS)


#: A ray from just above the ground to the zenith, with the sun at 60° from it.
ORIGIN = jnp.array([0.0, 0.0, 6360.5])
UP = jnp.array([0.0, 0.0, 1.0])
SUN = jnp.array([0.0, np.sin(np.pi / 3), 0.5])


def test_names_come_from_the_registry():
    # atmos.QUADRATURES (what scenes, the CLI and batch manifests accept) is the registry's
    # keys in order, the default first; each key is its class's own name.
    assert atmos.QUADRATURES == tuple(QUADRATURE_SCHEMES) == ("midpoint", "gauss")
    assert QUADRATURE_SCHEMES["midpoint"] is Midpoint and QUADRATURE_SCHEMES["gauss"] is Gauss
    for name, scheme in QUADRATURE_SCHEMES.items():
        assert issubclass(scheme, AbstractQuadrature) and scheme.name == name
    with pytest.raises(TypeError):
        QUADRATURE_SCHEMES["other"] = Midpoint  # read-only: new schemes join in _registry


@pytest.mark.parametrize("name", atmos.QUADRATURES)
def test_glsl_scheme_is_the_shaders_index(name):
    # The shaders choose a scheme by ATMOS_QUADRATURE, its index in atmos.QUADRATURES
    # (atmos/glsl/integrals.glsl, integrate_ray_with): each class names that index.
    assert glsl_scheme_index(name) == QUADRATURE_SCHEMES[name].glsl_scheme == atmos.QUADRATURES.index(name)


def test_glsl_schemes_are_contiguous_and_the_shader_and_viewer_use_them():
    # The shader's macro values come from the registry alone: contiguous from 0 (the viewer's select
    # sends a name's index in its list), listed in the generated source's comment, the default
    # scheme's value the macro's default.
    schemes = sorted(scheme.glsl_scheme for scheme in QUADRATURE_SCHEMES.values())
    assert schemes == list(range(len(QUADRATURE_SCHEMES)))
    source = atmos.generate_shader("glsl")
    for name in atmos.QUADRATURES:
        assert f"{glsl_scheme_index(name)} {name}" in source
    assert f"#define ATMOS_QUADRATURE {glsl_scheme_index(atmos.QUADRATURES[0])}\n" in source
    from atmos._app._viewer import _documents
    names = json.loads(_documents({})["/params.json"][0])["quadratures"]
    assert [glsl_scheme_index(name) for name in names] == schemes
    # and the GLSL backend bounds every scheme's sun steps
    from atmos._glsl import MAX_SHADER_SUN_STEPS

    assert set(MAX_SHADER_SUN_STEPS) == set(atmos.QUADRATURES)


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="quadrature must be one of"):
        quadrature_scheme("simpson", 4, 2)
    with pytest.raises(ValueError, match="quadrature must be one of"):
        glsl_scheme_index("simpson")
    with pytest.raises(ValueError, match="quadrature must be one of"):
        integrate_ray(_medium(), ORIGIN, UP, SUN, 4, 2, "simpson")
    with pytest.raises(atmos.SceneError, match="quadrature: must be one of midpoint, gauss"):
        atmos.render_rays(atmos.preset("earth"), np.asarray(ORIGIN)[None], np.asarray(UP)[None], SUN,
                          quadrature="simpson")


def test_schemes_are_static_configuration():
    # Only static fields: no array leaves, equal and hashable by value, so that each scheme
    # and step count compiles its own program (a static argument of jit and custom_jvp).
    scheme = quadrature_scheme("gauss", 10, 5)
    assert scheme == Gauss(view_steps=10, sun_steps=5) and hash(scheme) == hash(Gauss(10, 5))
    assert scheme != Gauss(10, 6) and Midpoint(10, 5) != Gauss(10, 5)
    assert jax.tree.leaves(scheme) == []
    with pytest.raises(TypeError):
        AbstractQuadrature(4, 2)  # abstract: view_sums and sun_depths are the schemes' own


def test_step_limits_are_the_schemes():
    # check_steps takes each scheme's max_steps: 4096 for midpoint, 256 for gauss (whose
    # Gauss–Legendre table grows as n⁴ to build).
    assert Midpoint.max_steps == MAX_STEPS == 4096 and Gauss.max_steps == MAX_GAUSS_STEPS == 256
    assert check_steps(MAX_STEPS, 1, "midpoint") == (MAX_STEPS, 1)
    assert check_steps(MAX_GAUSS_STEPS, MAX_GAUSS_STEPS, "gauss") == (MAX_GAUSS_STEPS, MAX_GAUSS_STEPS)
    with pytest.raises(atmos.SceneError, match="view_steps: must be at most 256 for the gauss quadrature, got 257"):
        check_steps(MAX_GAUSS_STEPS + 1, 8, "gauss")
    with pytest.raises(atmos.SceneError, match="sun_steps: must be between 1 and 4096, got 4097"):
        check_steps(16, MAX_STEPS + 1, "midpoint")


@pytest.mark.parametrize("name", atmos.QUADRATURES)
def test_name_and_scheme_integrate_alike(name):
    # integrate_ray by name is the registry's scheme through the ray's custom_jvp, bit for bit.
    medium = _medium()
    by_name = integrate_ray(medium, ORIGIN, UP, SUN, 4, 2, name)
    by_scheme = _integrate_with_jvp(medium, ORIGIN, UP, SUN, None, QUADRATURE_SCHEMES[name](4, 2))
    for a, b in zip(by_name, by_scheme):
        assert np.array_equal(a, b)


class _Transparent(AbstractQuadrature):
    """A scheme outside the registry that sees no air on the view ray: zero density lengths
    and in-scattering sums (for the test below)."""

    name: ClassVar[str] = "transparent"
    glsl_scheme: ClassVar[int] = -1
    max_steps: ClassVar[int] = 1

    def view_sums(self, geometry, medium, length, ends_on_ground, partials=False):
        zero, zero3 = jnp.zeros_like(length), jnp.zeros_like(medium.beta_R)
        sums = (zero,) * medium.components + (zero3, zero3)
        return sums + ((zero3,) * 8 + (zero, zero) if partials else ())

    def sun_depths(self, medium, q, b_sun, lit, partials=False):
        zero = jnp.zeros_like(q)
        return (zero,) * (medium.components + (2 if partials else 0))


def test_a_new_scheme_plugs_in():
    # The ray integral asks the scheme for its view sums and sun depths and nothing else:
    # a scheme seeing no air gives no radiance, a transmittance of 1 to the sky, and its
    # derivative (the hand-written forward mode, combining its partial sums) is zero.
    scheme = _Transparent(1, 1)
    assert isinstance(scheme, eqx.Module)
    medium = _medium()
    radiance, transmittance = _integrate_with_jvp(medium, ORIGIN, UP, SUN, None, scheme)
    assert np.array_equal(radiance, np.zeros(3)) and np.array_equal(transmittance, np.ones(3))

    def rendered(K_R):
        return _integrate_with_jvp(medium.replace(K_R=K_R), ORIGIN, UP, SUN, None, scheme)

    _, (t_radiance, t_transmittance) = jax.jvp(rendered, (medium["K_R"],), (jnp.ones_like(medium["K_R"]),))
    assert np.array_equal(t_radiance, np.zeros(3)) and np.array_equal(t_transmittance, np.zeros(3))
