"""The sky-view pass of the ``"tables"`` mode (real time): the table of the light around the
camera that it renders once per frame, and the cells pass that flags where the image integrates
directly; the lookup itself is in ``atmos/glsl/realtime.glsl``."""

from __future__ import annotations

from .._atmosphere import Atmosphere
from .._errors import InputError
from ._rules import _line_gauss_sum
from ._source import _VERSION, _assemble
from ._tables import TABLE_PASSES, TABLE_UNIFORMS, VIEW_TABLES

#: (width, height) of the sky-view table in texels: width azimuths over a half turn (the light
#: is mirror-symmetric about the plane of the zenith and the sun), height zenith angles, half of
#: them above the horizon or limb and half below, crowded towards it (Hillaire's square-root
#: mapping). Independent of the image's size. 128 azimuths are 1.4 degrees apart; the phases are
#: applied per pixel, so the table holds only the slowly varying integrals, and the pixels whose
#: texels straddle the planet's shadow are integrated directly (atmos/glsl/realtime.glsl).
SKY_VIEW_SIZE = (128, 128)

#: Gauss-Legendre nodes on each sky-view texel's view ray, and on each sun ray from them: the
#: pass integrates every texel's ray as the direct path's ``quadrature="gauss"`` does
#: (atmos/glsl/realtime.glsl), so that the tables mode's only error is the lookup's; the pixels
#: integrated directly use the same nodes. 12×6 leaves the parity scenes' p99 against JAX's
#: gauss 16×8 what it was at 16×8 (tests/test_glsl_realtime.py) at ~35 % less cost.
SKY_VIEW_STEPS = 12
SKY_VIEW_SUN_STEPS = 6
#: Cells of the orders ≥ 2 march (``multiple_scattering_view``) of each texel and directly
#: integrated pixel: the reference's 16 (at 12 the ground's p99 rises from 7.2e-4 to 5.4e-3).
SKY_VIEW_MULTIPLE_STEPS = 16

#: The sky-view pass's three RGBA colour attachments, as the image shader's samplers name them:
#: (S_R, T red), (S_M, T green), (orders >= 2 + the ground, T blue).
SKY_VIEW_TEXTURES = ("u_sky_view_rayleigh", "u_sky_view_mie", "u_sky_view_rest")

#: The table passes that the sky-view pass needs, by scattering (run once per atmosphere, not per
#: frame): none for single scattering (its sun rays are integrated), the multiple-scattering
#: tables (and the transmittance table they are built from) for the orders >= 2.
REALTIME_TABLES = {"single": (), "multiple": TABLE_PASSES}


def _realtime_defines() -> str:
    width, height = SKY_VIEW_SIZE
    return ("// The table-driven path (atmos/glsl/realtime.glsl): the sky-view table's size and its march.\n"
            f"#define ATMOS_REALTIME 1\n#define SKY_VIEW_WIDTH {width}\n#define SKY_VIEW_HEIGHT {height}\n"
            f"#define SKY_VIEW_STEPS {SKY_VIEW_STEPS}\n#define SKY_VIEW_SUN_STEPS {SKY_VIEW_SUN_STEPS}\n"
            f"#define SKY_VIEW_MULTIPLE_STEPS {SKY_VIEW_MULTIPLE_STEPS}\n" + _line_gauss_sum(SKY_VIEW_SUN_STEPS))


def _sky_view_main() -> str:
    reads = "".join(f"uniform sampler2D {TABLE_UNIFORMS[name]};\n" for name in VIEW_TABLES)
    width, height = SKY_VIEW_SIZE
    outputs = "".join(f"layout(location = {k}) out vec4 {name[2:]};\n" for k, name in enumerate(SKY_VIEW_TEXTURES))
    out_names = ", ".join(name[2:] for name in SKY_VIEW_TEXTURES)
    ms_arguments = ", ".join(TABLE_UNIFORMS[name] for name in VIEW_TABLES)
    return f"""
// ---- Sky-view pass ({width} x {height} texels, one per fragment, three colour attachments) ----

uniform vec3 u_camera_position;  // camera centre [km], planet-centred (the image's)
uniform vec3 u_sun_direction;  // unit direction towards the sun
#if ATMOS_SCATTERING == 1
// Rendered by the multiple-scattering passes.
{reads}#endif

{outputs}
void main() {{
  // Fragment (i + 1/2, j + 1/2) of a {width} x {height} viewport computes texel (i, j).
  ivec2 texel = ivec2(gl_FragCoord.xy);
  sky_view_texel(atmosphere_parameters(), u_camera_position, u_sun_direction,
#if ATMOS_SCATTERING == 1
                 {ms_arguments},
#endif
                 texel, {out_names});
}}
"""


def _sky_view_cells_main() -> str:
    width, height = SKY_VIEW_SIZE
    samplers = "".join(f"uniform sampler2D {name};\n" for name in SKY_VIEW_TEXTURES)
    return f"""
// ---- Cells pass ({width} x {height} cells, one per fragment, one colour attachment) ----

// The sky-view pass's textures of this frame.
{samplers}
layout(location = 0) out vec4 sky_view_cell;

void main() {{
  // Fragment (i + 1/2, r + 1/2) flags cell (i, r): 1 where it is integrated directly (realtime.glsl).
  sky_view_cell = vec4(sky_view_cell_flag({", ".join(SKY_VIEW_TEXTURES)}, ivec2(gl_FragCoord.xy)), 0.0, 0.0, 1.0);
}}
"""


def generate_sky_view_shader(target: str = "glsl", atmosphere: Atmosphere | None = None, baked: bool = False,
                             cells: bool = False) -> str:
    """GLSL source of the sky-view pass of the ``"tables"`` mode (run once per frame).

    Drawn over a full-screen triangle into a viewport of :data:`SKY_VIEW_SIZE` texels with three
    RGBA32F (or RGBA16F) colour attachments, it writes the sky-view table around the camera at
    ``u_camera_position`` for the sun ``u_sun_direction``: location 0 (S_R, T red), 1 (S_M,
    T green), 2 (orders ≥ 2 and the ground, T blue), which the image shader of
    ``generate_shader(target, mode="tables")`` reads as :data:`SKY_VIEW_TEXTURES`. With
    ``#define ATMOS_SCATTERING 1`` it reads ``u_multiple_table``, ``u_irradiance_table`` and
    ``u_mie_moments_table`` (the passes of :data:`REALTIME_TABLES`, run when the atmosphere
    changes); single scattering needs no table.

    Parameters
    ----------
    target
        ``"glsl"`` or ``"webgl"``.
    atmosphere, baked
        As for :func:`generate_shader` (the pass reads the same ``u_<key>`` uniforms).
    cells
        Instead, the cells pass that llvmpipe's two image draws need (atmos._gl): run after the
        sky-view pass over the same :data:`SKY_VIEW_SIZE` viewport, it reads the three textures and
        writes to one attachment 1 where the cell of texels (i..i+1, r..r+1) is to be integrated
        directly, 0 elsewhere; ``generate_shader(mode="tables")`` with ``#define SKY_VIEW_PASS 1``
        reads it as ``u_sky_view_cells``.

    Examples
    --------
    >>> src = generate_sky_view_shader("webgl")
    >>> "layout(location = 2) out vec4 sky_view_rest;" in src
    True
    """
    if target not in _VERSION:
        raise InputError("--target", f"the sky-view pass exists for the glsl and webgl targets, not {target!r}")
    entry = _sky_view_cells_main() if cells else _sky_view_main()
    return _assemble(target, atmosphere, baked, entry, _realtime_defines(), realtime=True)
