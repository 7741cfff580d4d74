"""Compile-time loop bounds of the generated shaders: the step counts are uniforms up to these."""

from __future__ import annotations

#: Compile-time loop bounds (the step counts are uniforms up to these; the gauss quadrature
#: keeps its sun-ray nodes in an array of MAX_GAUSS_SUN_STEPS).
MAX_VIEW_STEPS = 512
MAX_SUN_STEPS = 256
MAX_GAUSS_SUN_STEPS = 64

#: Largest node count whose Gauss–Legendre rule the generated shaders carry as constant arrays
#: (every sun ray, the transmittance texels, the multiple-scattering directions, and gauss view
#: sums of up to this many nodes); the shader finds the nodes of larger rules by Newton's method.
GAUSS_RULE_STEPS = MAX_GAUSS_SUN_STEPS

#: The shaders' sun-step bound of each quadrature (atmos.QUADRATURES), by name.
MAX_SHADER_SUN_STEPS = {"midpoint": MAX_SUN_STEPS, "gauss": MAX_GAUSS_SUN_STEPS}
