"""Quadrature rules carried into the shaders as constant arrays of float32 nodes and weights
(rounded from numpy's float64 rules as JAX rounds them, so the shader sums what JAX sums)."""

from __future__ import annotations

import numpy as np

from ._limits import GAUSS_RULE_STEPS
from ._literals import float_literal


def _mie_phase_rule() -> str:
    """The Mie moments pass's Gauss–Legendre rule in the cosine as constant arrays, numpy's
    float64 nodes rounded to float32 as :func:`atmos._integrator._multiple.mie_moments` rounds
    them. Not computed in the shader: Newton's method for 128 nodes takes ~10⁵ loop
    iterations, past llvmpipe's limit of 65 535 per loop (it silently stops there)."""
    from .._integrator._gauss import gauss_legendre
    from .._integrator._multiple import _PHASE_NODES

    nodes, weights = gauss_legendre(_PHASE_NODES)

    def array(name, values):
        body = ",\n  ".join(", ".join(float_literal(v) for v in values[k:k + 8]) for k in range(0, len(values), 8))
        return f"const float {name}[MIE_PHASE_NODES] = float[MIE_PHASE_NODES](\n  {body});\n"

    return ("// The Mie moments' rule (numpy's Gauss-Legendre nodes and weights on [-1, 1], rounded to float32).\n"
            "#define ATMOS_MIE_PHASE_RULE\n" + array("MIE_PHASE_COSINES", nodes) + array("MIE_PHASE_WEIGHTS", weights))


def gauss_rule_table(n_max: int = GAUSS_RULE_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss–Legendre rules of 1 to ``n_max`` nodes on [-1, 1] as the shaders carry them:
    float32 nodes and weights, numpy's float64 values rounded once, as JAX's
    ``jnp.asarray(gauss_legendre(n), float32)`` rounds them.

    numpy symmetrises its rules (``x = (x - x[::-1]) / 2``), so node ``n - 1 - k`` is exactly
    ``-x_k`` and has node k's weight: only the first ``ceil(n / 2)`` nodes of each rule (the
    negative ones and, for odd n, the 0 in the middle) are stored. Rule n starts at
    ``n * n // 4`` (the sum of ``ceil(m / 2)`` over m < n), so the arrays hold
    ``(n_max + 1)² // 4`` entries: 1 056 for 64 nodes instead of 2 080.

    Examples
    --------
    >>> nodes, weights = gauss_rule_table(3)
    >>> nodes.dtype, len(nodes), [round(float(v), 6) for v in nodes[3 * 3 // 4:]]
    (dtype('float32'), 4, [-0.774597, 0.0])
    """
    from .._integrator._gauss import gauss_legendre

    nodes, weights = [], []
    for n in range(1, n_max + 1):
        x, w = gauss_legendre(n)
        half = (n + 1) // 2
        nodes.append(x[:half])
        weights.append(w[:half])
    return np.concatenate(nodes).astype(np.float32), np.concatenate(weights).astype(np.float32)


def _gauss_rules() -> str:
    """``GAUSS_RULE_STEPS`` and the arrays ``GAUSS_NODES`` / ``GAUSS_WEIGHTS`` of
    :func:`gauss_rule_table`, which ``gauss_legendre_node`` in ``integrals.glsl`` reads
    (``ATMOS_GAUSS_RULES`` tells it they are there)."""
    nodes, weights = gauss_rule_table()
    size = len(nodes)

    def array(name, values):
        body = ",\n  ".join(", ".join(float_literal(v) for v in values[k:k + 8]) for k in range(0, size, 8))
        return f"const float {name}[{size}] = float[{size}](\n  {body});\n"

    return ("// Gauss-Legendre rules of 1 to GAUSS_RULE_STEPS nodes on [-1, 1] (numpy's, rounded to float32 as\n"
            "// JAX rounds them): the first ceil(n/2) nodes and weights of rule n from index n*n/4; node\n"
            "// n-1-k is -node k with node k's weight (gauss_legendre_node in the library reads them).\n"
            f"#define ATMOS_GAUSS_RULES\n#define GAUSS_RULE_STEPS {GAUSS_RULE_STEPS}\n"
            + array("GAUSS_NODES", nodes) + array("GAUSS_WEIGHTS", weights))


def _line_gauss_sum(steps: int) -> str:
    """``ATMOS_LINE_STEPS`` and ``line_gauss_sum``: the sum of ``line_depth_gauss`` (integrals.glsl)
    over the ``steps``-node rule unrolled, each node and weight a float32 literal (numpy's rule
    rounded once, the values :func:`gauss_rule_table` carries: numpy's rule is symmetric, so
    ``gauss_legendre_node``'s mirrored nodes are these to the bit), the terms added in the loop's
    order."""
    from .._integrator._gauss import gauss_legendre

    nodes, weights = (values.astype(np.float32) for values in gauss_legendre(steps))
    terms = "".join(f"  total += line_depth_term({float_literal(w)}, centre + half_width * {float_literal(x)}, "
                    "c, p, p_altitude, H);\n" for x, w in zip(nodes, weights))
    return (f"// The line integrals' {steps}-node Gauss-Legendre rule unrolled (line_depth_gauss in the library).\n"
            f"#define ATMOS_LINE_STEPS {steps}\n"
            "float line_depth_term(float weight, float z, float c, float p, float p_altitude, float H);\n"
            "float line_gauss_sum(float centre, float half_width, float c, float p, float p_altitude, float H) {\n"
            "  float total = 0.0;\n" + terms + "  return total;\n}\n")
