"""The Gauss–Legendre rules baked into the generated shaders (``GAUSS_NODES`` /
``GAUSS_WEIGHTS``, :func:`atmos._glsl.gauss_rule_table`): bit for bit the float32 nodes and
weights that the JAX ``"gauss"`` quadrature uses, in the source and as the shader reads them."""

from __future__ import annotations

import re

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import require_gl

from atmos import _glsl
from atmos._glsl import GAUSS_RULE_STEPS, TARGETS, generate_shader, generate_table_shader
from atmos._integrator._gauss import _gauss_legendre_table, gauss_legendre

#: Rules past the arrays (found by Newton's method in the shader) that the GL test reads too.
NEWTON_RULES = 8


def jax_rule(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rule n as the JAX line depths use it: ``jnp.asarray(gauss_legendre(n), float32)``."""
    return tuple(np.asarray(jnp.asarray(a, jnp.float32)) for a in gauss_legendre(n))


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).view(np.uint32)


def source_arrays(source: str) -> tuple[np.ndarray, np.ndarray]:
    """The two baked arrays of a generated shader, each literal read as float32."""
    arrays = []
    for name in ("GAUSS_NODES", "GAUSS_WEIGHTS"):
        match = re.search(rf"const float {name}\[(\d+)\] = float\[\1\]\(([^)]*)\);", source)
        assert match, name
        values = [np.float32(v) for v in match.group(2).replace("\n", " ").split(",")]
        assert len(values) == int(match.group(1))
        arrays.append(np.asarray(values, dtype=np.float32))
    return tuple(arrays)


def full_rule(nodes: np.ndarray, weights: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rule n rebuilt from the half-rule arrays as gauss_legendre_node reads them (node n-1-k = -node k)."""
    start, half = n * n // 4, (n + 1) // 2
    x, w = nodes[start:start + half], weights[start:start + half]
    mirrored = n - half
    return np.concatenate([x, -x[:mirrored][::-1]]), np.concatenate([w, w[:mirrored][::-1]])


def test_table_layout_is_the_half_rules_back_to_back():
    """Rule n starts at n²//4 (the ceil(m/2) of the rules before it) and the arrays end at (N + 1)²//4."""
    nodes, weights = _glsl.gauss_rule_table()
    assert nodes.dtype == weights.dtype == np.float32
    assert len(nodes) == len(weights) == (GAUSS_RULE_STEPS + 1) ** 2 // 4
    starts = np.cumsum([0] + [(m + 1) // 2 for m in range(1, GAUSS_RULE_STEPS)])
    assert list(starts) == [n * n // 4 for n in range(1, GAUSS_RULE_STEPS + 1)]


def test_gauss_rule_steps_cover_every_rule_but_long_view_sums():
    """The sun rays (up to MAX_GAUSS_SUN_STEPS), the transmittance texels and the multiple-scattering directions all read
    the arrays; only gauss view sums of more than GAUSS_RULE_STEPS nodes fall back to Newton's method."""
    from atmos._integrator._multiple import REALTIME_TABLE_SIZES
    from atmos._integrator._transmittance import TRANSMITTANCE_NODES

    sizes = REALTIME_TABLE_SIZES
    assert max(_glsl.MAX_GAUSS_SUN_STEPS, TRANSMITTANCE_NODES, sizes.ground_directions, sizes.sky_directions) \
        <= GAUSS_RULE_STEPS < _glsl.MAX_VIEW_STEPS


@pytest.mark.parametrize("target", TARGETS)
def test_baked_rules_equal_the_jax_nodes_and_weights_bit_for_bit(target):
    """In every target's source, every rule of 1 to GAUSS_RULE_STEPS nodes, rebuilt from the literals as the shader
    mirrors them, has the bits of JAX's float32 nodes and weights (its line depths' and its view sums' table rows)."""
    nodes, weights = source_arrays(generate_shader(target))
    assert np.array_equal(bits(nodes), bits(_glsl.gauss_rule_table()[0]))
    view_x, view_w = _gauss_legendre_table(GAUSS_RULE_STEPS)
    for n in range(1, GAUSS_RULE_STEPS + 1):
        x, w = full_rule(nodes, weights, n)
        expected_x, expected_w = jax_rule(n)
        # 0.0 == -0.0: the middle node of an odd rule is +0 in both, but compare values, then bits elsewhere.
        assert np.array_equal(x, expected_x) and np.array_equal(bits(w), bits(expected_w)), n
        assert np.array_equal(bits(x[x != 0]), bits(expected_x[expected_x != 0])), n
        assert np.array_equal(x, np.asarray(jnp.asarray(view_x[n, :n], jnp.float32))), n
        assert np.array_equal(w, np.asarray(jnp.asarray(view_w[n, :n], jnp.float32))), n


def test_table_passes_carry_the_rules_too():
    """The transmittance and multiple-scattering passes (gauss line depths, direction rules) get the same arrays."""
    for name in ("transmittance", "multiple", "irradiance"):
        nodes, _ = source_arrays(generate_table_shader(name))
        assert np.array_equal(bits(nodes), bits(_glsl.gauss_rule_table()[0])), name


def test_library_alone_falls_back_to_newton():
    """The library compiled without the generated arrays (no ATMOS_GAUSS_RULES) keeps Newton's method."""
    library = _glsl.library_source()
    assert "#ifdef ATMOS_GAUSS_RULES" in library and "GAUSS_NODES" not in library.split("#ifdef ATMOS_GAUSS_RULES")[0]
    assert "const float GAUSS_NODES" not in library


@pytest.fixture(scope="module")
def shader_rules():
    """(node, weight) that gauss_legendre_node returns in the glsl target on this machine's GL (llvmpipe here), rule n
    on row n - 1, node k in column k, for n up to GAUSS_RULE_STEPS + NEWTON_RULES."""
    _gl = require_gl()
    ctx = _gl.gl_context()
    size = GAUSS_RULE_STEPS + NEWTON_RULES
    entry = """
layout(location = 0) out vec4 rule;

void main() {
  ivec2 texel = ivec2(gl_FragCoord.xy);  // column k, row n - 1
  int n = texel.y + 1, k = texel.x;
  float node = 0.0, weight = 0.0;
  if (k < n) gauss_legendre_node(n, k, node, weight);
  rule = vec4(node, weight, 0.0, 1.0);
}
"""
    fragment = _glsl._assemble("glsl", None, False, entry)
    program = ctx.program(vertex_shader=_gl._VERTEX_VERSION["glsl"] + _gl._VERTEX_SHADER, fragment_shader=fragment)
    vao = ctx.vertex_array(program, [])
    texture = ctx.texture((size, size), 4, dtype="f4")
    framebuffer = ctx.framebuffer(color_attachments=[texture])
    try:
        framebuffer.use()
        ctx.viewport = (0, 0, size, size)
        vao.render(vertices=3)
        ctx.finish()
        data = np.frombuffer(framebuffer.read(components=4, dtype="f4"), dtype=np.float32).reshape(size, size, 4)
    finally:
        for resource in (framebuffer, texture, vao, program):
            resource.release()
    return data[..., 0].copy(), data[..., 1].copy()


def test_shader_reads_the_jax_rules_bit_for_bit(shader_rules):
    """Compiled and run, gauss_legendre_node returns JAX's float32 nodes and weights exactly for every rule of up to
    GAUSS_RULE_STEPS nodes (the compiler parsed each literal to the intended float, and the mirroring is right)."""
    nodes, weights = shader_rules
    for n in range(1, GAUSS_RULE_STEPS + 1):
        expected_x, expected_w = jax_rule(n)
        assert np.array_equal(nodes[n - 1, :n], expected_x), n
        assert np.array_equal(bits(weights[n - 1, :n]), bits(expected_w)), n


def test_newton_fallback_beyond_the_arrays_is_close(shader_rules):
    """Past the arrays, Newton's method in float32 gives numpy's nodes to 1e-6 and weights to 5e-4 relative (the
    weights lose digits through P_n' and 1 - x² in float32: measured 4e-8 and 1.6e-4 on llvmpipe for 65 to 72 nodes,
    the error the arrays remove below)."""
    nodes, weights = shader_rules
    worst_x = worst_w = 0.0
    for n in range(GAUSS_RULE_STEPS + 1, GAUSS_RULE_STEPS + NEWTON_RULES + 1):
        x, w = gauss_legendre(n)
        worst_x = max(worst_x, float(np.abs(nodes[n - 1, :n] - x).max()))
        worst_w = max(worst_w, float((np.abs(weights[n - 1, :n] - w) / w).max()))
    print(f"Newton past the arrays: |Δx| max {worst_x:.2e}, |Δw|/w max {worst_w:.2e}")
    assert worst_x <= 1e-6 and worst_w <= 5e-4
