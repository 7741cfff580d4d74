"""The table passes of ``scattering="multiple"``: one fragment shader per table, one texel a fragment."""

from __future__ import annotations

from .._atmosphere import Atmosphere
from .._errors import InputError
from ._rules import _mie_phase_rule
from ._source import _VERSION, _assemble
from ._tables import TABLE_PASSES, TABLE_READS, TABLE_UNIFORMS, table_shape


def _table_main(name: str) -> str:
    reads = TABLE_READS[name]
    samplers = "".join(f"uniform sampler2D {TABLE_UNIFORMS[r]};  // rendered by the {r} pass\n" for r in reads)
    arguments = "".join(f", {TABLE_UNIFORMS[r]}" for r in reads)
    width, height = table_shape(name)
    return f"""
// ---- Table pass: {name} ({width} x {height} texels, one per fragment) ----

{samplers}layout(location = 0) out vec4 table_texel;

void main() {{
  // Fragment (i + 1/2, j + 1/2) of a {width} x {height} viewport computes texel (i, j).
  ivec2 texel = ivec2(gl_FragCoord.xy);
  table_texel = vec4({name}_texel(atmosphere_parameters(){arguments}, texel), 1.0);
}}
"""


def generate_table_shader(name: str, target: str = "glsl", atmosphere: Atmosphere | None = None) -> str:
    """GLSL source of one table pass of ``scattering="multiple"``.

    Parameters
    ----------
    name
        One of :data:`TABLE_PASSES`: ``"transmittance"`` (optical depths to the top of the
        atmosphere), ``"mie_moments"`` (λ_0..2 of the Mie phase, one texel), ``"multiple"``
        (the moments Ψ_lm of the light of orders ≥ 2; reads ``u_transmittance_table``) or
        ``"irradiance"`` (the sky's light on the ground; reads the three others,
        :data:`TABLE_READS`). Run them in that order.
    target
        ``"glsl"`` or ``"webgl"``.
    atmosphere
        Values for the uniforms' comments (the shader reads the same ``u_<key>`` uniforms as
        :func:`generate_shader`'s, so a parameter change needs only a re-run).

    Returns
    -------
    A fragment shader that, drawn over a full-screen triangle into a viewport of
    :func:`table_shape` texels, writes ``vec4(texel RGB, 1)`` to ``location 0`` (an RGBA32F
    colour attachment).

    Examples
    --------
    >>> ("irradiance_texel(atmosphere_parameters(), u_transmittance_table, u_multiple_table, u_mie_moments_table, "
    ...  "texel)") in generate_table_shader("irradiance")
    True
    """
    if name not in TABLE_PASSES:
        raise InputError("table", f"unknown table pass {name!r} (known: {', '.join(TABLE_PASSES)})")
    if target not in _VERSION:
        raise InputError("--target", f"table passes exist for the glsl and webgl targets, not {target!r}")
    return _assemble(target, atmosphere, False, _table_main(name), _mie_phase_rule() if name == "mie_moments" else "")
