"""The view table (``atmos._integrator._view_table``): the orders ≥ 2 seen from one origin,
tabulated by direction, against the per-ray march it stands for.

Each test says in one sentence which property it checks.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tree_isfinite, unit

import atmos
import fitting
from atmos.internal import (
    Medium,
    ViewTable,
    ViewTableSizes,
    atmosphere_tables,
    clear_table_cache,
    multiple_for,
    origin_view_table,
    view_rays,
)

#: Small tables for the tests that look at nodes (the default's 64 + 32 by 32 elsewhere).
SMALL = ViewTableSizes(sky=9, ground=7, azimuths=5)


def views(atmosphere, size):
    """[(name, origins, directions, sun)]: the example ground view and the whole planet from
    space, every pixel that meets the atmosphere."""
    found = []
    for name in ("ground", "space"):
        scene = atmos.example_scene(name, width=size, height=size, atmosphere=atmosphere)
        origins, directions, _ = view_rays(scene.camera)
        found.append((name, np.asarray(origins), np.asarray(directions), np.asarray(scene.sun_direction)))
    return found


def march_and_lookup(atmosphere, origins, directions, sun, sizes=None, **options):
    """The multiple-scattering radiance of the rays marched per ray, and looked up in the
    view table of their shared origin."""
    medium = Medium.of(atmosphere)
    tables = atmosphere_tables(medium)
    extra = {} if sizes is None else {"sizes": sizes}
    view = origin_view_table(medium, tables, jnp.asarray(origins[0]), jnp.asarray(sun, origins.dtype),
                             options.get("view_steps", 16), **extra)
    def run(found):
        return np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, scattering="multiple",
                                            tables=found, **options), np.float64)

    return run(tables), run(view), view


def relative_errors(candidate, reference):
    """|Δ| over max(the reference, 1e-3 of its brightest), the largest channel (as the
    multiple-scattering benchmark measures)."""
    floor = 1e-3 * reference.max()
    return np.abs(candidate - reference).max(axis=1) / np.maximum(reference.max(axis=1), floor)


def test_the_nodes_are_the_march():
    """Looked up exactly at its nodes (off the horizon, whose node is the tangent limit), the
    table gives what the per-ray march gives along the same directions."""
    atmosphere = atmos.preset("earth_full")
    scene = atmos.example_scene("ground", width=4, height=4)
    origin = np.asarray(view_rays(scene.camera)[0][0])
    sun = unit([0.3, 0.6, 0.5])
    medium = Medium.of(atmosphere)
    view = origin_view_table(medium, atmosphere_tables(medium), jnp.asarray(origin), jnp.asarray(sun, jnp.float32),
                             16, SMALL)
    up, x_axis, y_axis = np.asarray(view.frame, np.float64)
    horizon, top = float(view.horizon), float(view.top)
    directions = []
    for k in range(1, SMALL.sky):
        for j in range(SMALL.azimuths):
            theta = horizon - (horizon - top) * (k / (SMALL.sky - 1)) ** 2
            phi = math.pi * j / (SMALL.azimuths - 1)
            directions.append(math.sin(theta) * (math.cos(phi) * x_axis + math.sin(phi) * y_axis) + math.cos(theta) * up)
    for k in range(1, SMALL.ground):
        theta = horizon + (math.pi - horizon) * (k / (SMALL.ground - 1)) ** 2
        directions.append(math.sin(theta) * x_axis + math.cos(theta) * up)
    directions = np.asarray([unit(d) for d in directions], np.float32)
    origins = np.repeat(origin[None], len(directions), axis=0)
    march = np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, scattering="multiple"))
    looked_up = np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, scattering="multiple",
                                             tables=view))
    # Float32 rounding of the node's coordinates (θ, φ recomputed from the direction).
    np.testing.assert_allclose(looked_up, march, rtol=2e-4, atol=1e-7)


@pytest.mark.parametrize("name, p95_bound, max_bound", [("ground", 2e-4, 5e-3), ("space", 2e-2, 0.15)])
def test_interpolation_against_the_march(name, p95_bound, max_bound):
    """Between its nodes the table stays within what the benchmark measures of the march,
    from the ground (≤ 0.01% at p95, 128² there) and from space (the terminator: ~0.7%),
    on a lit ground with absorption (earth_full)."""
    atmosphere = atmos.preset("earth_full")
    (_, origins, directions, sun), = [v for v in views(atmosphere, 48) if v[0] == name]
    keep = np.asarray(atmos.internal.rays_meet_sphere(origins, directions, float(atmosphere.atmosphere_radius)))
    march, looked_up, _ = march_and_lookup(atmosphere, origins[keep], directions[keep], sun)
    errors = relative_errors(looked_up, march)
    assert np.percentile(errors, 95) < p95_bound and errors.max() < max_bound


def test_render_looks_up_large_views_and_marches_small_ones():
    """``render`` takes the orders ≥ 2 of a one-origin view from its view table once the
    rays outnumber twice the table's nodes, and marches them per ray below that or for rays
    of many origins; either way within the table's error of each other."""
    atmosphere = atmos.preset("earth")
    medium = Medium.of(atmosphere)
    tables = atmosphere_tables(medium)
    origins = jnp.asarray([[0.0, 0.0, 6360.002]] * 2)
    sun = jnp.asarray([0.0, 0.6, 0.8])
    threshold = 2 * atmos.internal.ViewTableSizes().rays
    assert isinstance(multiple_for(medium, tables, origins, sun, 16, threshold, True), ViewTable)
    assert multiple_for(medium, tables, origins, sun, 16, threshold - 1, True) is tables
    assert multiple_for(medium, tables, origins, sun, 16, threshold, False) is tables
    assert multiple_for(medium, None, origins, sun, 16, threshold, True) is None
    scene = atmos.example_scene("ground", width=80, height=80)  # 6400 rays: the table
    image = np.asarray(atmos.render(atmosphere, scene.camera, scene.sun_direction, scattering="multiple"))
    origins, directions, _ = view_rays(scene.camera)
    march = np.asarray(atmos.render_rays(atmosphere, origins, directions, scene.sun_direction,
                                         scattering="multiple")).reshape(image.shape)
    assert not np.array_equal(image, march)
    assert relative_errors(image.reshape(-1, 3), march.reshape(-1, 3)).max() < 5e-3


def test_jacobians_are_finite_and_exact():
    """Derivatives through the table (its build and its spline, inside the rays' hand-written
    derivative) are finite for rays at the zenith, the nadir, along the horizon and towards
    and away from the sun, with respect to the atmosphere and to the directions, and agree
    with central differences."""
    atmosphere = atmos.preset("earth")
    origin = np.array([0.0, 0.0, 6360.002])
    sun = unit([0.0, 0.6, 0.8])
    horizon = -math.sqrt(1.0 - (6360.0 / 6360.002) ** 2)
    directions = np.asarray([[0, 0, 1], [0, 0, -1], unit([0, 1, horizon]), unit([0, -1, horizon]),
                             unit([1, 0, 0.1]), unit([0, 1, 0.2]), unit([0, -1, -0.3])], np.float32)
    origins = np.repeat(origin[None], len(directions), axis=0)

    def radiance(K_M, directions):
        changed = atmosphere.replace(K_M=K_M)
        medium = Medium.of(changed)
        view = origin_view_table(medium, atmosphere_tables(medium), jnp.asarray(origin, jnp.float32),
                                 jnp.asarray(sun, jnp.float32), 16, SMALL)
        return atmos.render_rays(changed, origins, directions, sun, scattering="multiple", tables=view)

    K_M = jnp.asarray(float(atmosphere.K_M), jnp.float32)
    d_K, d_directions = jax.jacfwd(radiance, argnums=(0, 1))(K_M, jnp.asarray(directions))
    assert tree_isfinite((d_K, d_directions))
    step = 1e-2 * float(K_M)
    central = (radiance(K_M + step, directions) - radiance(K_M - step, directions)) / (2 * step)
    # Float32 central differences carry a rounding error of ~1e-7/1e-2 of the radiance, the
    # same for the per-ray march (in float64 both agree with them to 1e-8, converging as
    # step², measured): an absolute tolerance on the scale of the largest derivative.
    d_K = np.asarray(d_K)
    np.testing.assert_allclose(d_K, np.asarray(central), rtol=2e-3, atol=1e-3 * np.abs(d_K).max())


def test_float64():
    """Under ``jax_enable_x64`` the table is built and looked up in float64, within the
    float32 test's bound of the march."""
    with jax.enable_x64(True):
        atmosphere = atmos.preset("earth")
        (_, origins, directions, sun), = [v for v in views(atmosphere, 12) if v[0] == "ground"]
        march, looked_up, view = march_and_lookup(atmosphere, origins, directions, sun)
        assert view.table.dtype == jnp.float64
        assert relative_errors(looked_up, march).max() < 5e-3


def test_tables_are_kept_per_concrete_atmosphere():
    """``render`` builds an atmosphere's tables once for a sequence of renders, builds new
    ones when any value changes, and keeps none built inside someone else's trace."""
    from atmos._render import _TABLE_CACHE, tables_for

    clear_table_cache()
    earth = atmos.preset("earth")
    first = tables_for(Medium.of(earth), "multiple")
    assert tables_for(Medium.of(earth), "multiple") is first
    assert tables_for(Medium.of(earth.replace(g=0.7)), "multiple") is not first
    assert tables_for(Medium.of(earth), "single") is None
    clear_table_cache()
    scene = atmos.example_scene("ground", width=4, height=4)
    render = jax.jit(lambda s: atmos.render(earth, scene.camera, s, scattering="multiple"))
    inside = np.asarray(render(jnp.asarray(scene.sun_direction)))
    assert len(_TABLE_CACHE) == 0
    outside = np.asarray(atmos.render(earth, scene.camera, scene.sun_direction, scattering="multiple"))
    np.testing.assert_allclose(inside, outside, rtol=1e-5)


def test_fits_of_large_views_look_up_what_render_looks_up():
    """A multiple-scattering fit of one large view (one camera, one sun) takes its orders ≥ 2
    from the view table, so its model at the start is the render of the start; fits of
    small views, or of images under different suns, march every ray."""
    from fitting._problem import build_problem, model_radiance, view_table_worth_it

    earth = atmos.preset("earth")
    scene = atmos.example_scene("ground", width=64, height=64)
    target = np.asarray(atmos.render(earth, scene.camera, scene.sun_direction, scattering="multiple"))
    image = fitting.FitImage(target, scene.camera, scene.sun_direction)
    small = atmos.example_scene("ground", width=16, height=16)
    assert view_table_worth_it("multiple", [image])
    assert not view_table_worth_it("single", [image])
    assert not view_table_worth_it("multiple", [fitting.FitImage(target[:16, :16], small.camera, small.sun_direction)])
    other_sun = fitting.FitImage(target, scene.camera, [0.0, 1.0, 0.1])
    assert not view_table_worth_it("multiple", [image, other_sun])
    prepared = build_problem([image], earth, free=("K_M",), scattering="multiple")
    problem = prepared.problem
    assert problem.view_table
    model = model_radiance(problem, problem.medium, problem.origins, problem.directions, problem.suns)
    np.testing.assert_allclose(model[:target.size // 3], target.reshape(-1, 3), rtol=1e-5, atol=1e-7)
