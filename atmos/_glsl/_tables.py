"""The tables of ``scattering="multiple"`` as the shaders hold them: the passes that render them,
what each reads, the sampler uniforms, the texture layouts and the ``#define`` lines of their sizes."""

from __future__ import annotations

import math

from .._integrator import REALTIME_TABLE_SIZES
from .._integrator._multiple import harmonic_indices
from ._literals import float_literal

#: Moments a texel of the multiple-scattering table holds: the real-time tables' degree 2 (six).
_MOMENTS = len(harmonic_indices(REALTIME_TABLE_SIZES.degree))

#: The passes that build the tables of ``scattering="multiple"``, in the order they run: each
#: renders one texel per fragment into an RGBA32F texture that the later passes (and the
#: main shader) read with ``texelFetch``. Each is named after its field of
#: :class:`atmos._integrator.ScatteringTables`.
TABLE_PASSES = ("transmittance", "mie_moments", "multiple", "irradiance")

#: The earlier tables each pass reads, in the order its ``<name>_texel`` function takes them.
TABLE_READS = {"transmittance": (), "mie_moments": (), "multiple": ("transmittance",),
               "irradiance": ("transmittance", "multiple", "mie_moments")}

#: The tables the main shader reads (with ``ATMOS_SCATTERING 1``), in the order
#: ``multiple_scattering_view`` takes them.
VIEW_TABLES = ("multiple", "irradiance", "mie_moments")

#: The sampler uniform through which later passes and the main shader read each table.
TABLE_UNIFORMS = {name: f"u_{name}_table" for name in TABLE_PASSES}


def table_shape(name: str) -> tuple[int, int]:
    """(width, height) in texels of a table's texture: texel (i, j) is the JAX table's
    ``[i, j]``, except the multiple-scattering moments (``[i, j, l]`` is texel
    ``(l · n_h + i, j)``: one block per harmonic, side by side), the irradiance (``[j]``, one
    row) and the Mie moments (``[l]`` is channel l of the one texel)."""
    sizes = REALTIME_TABLE_SIZES
    return {"transmittance": sizes.transmittance, "mie_moments": (1, 1),
            "multiple": (_MOMENTS * sizes.multiple[0], sizes.multiple[1]),
            "irradiance": (sizes.multiple[1], 1)}[name]


def _table_defines() -> str:
    """The table sizes and direction rules as ``#define`` lines (from REALTIME_TABLE_SIZES)."""
    from .._integrator._multiple import _PHASE_NODES as PHASE_NODES
    from .._integrator._transmittance import TRANSMITTANCE_NODES

    sizes = REALTIME_TABLE_SIZES
    values = {
        "TRANSMITTANCE_WIDTH": sizes.transmittance[0], "TRANSMITTANCE_HEIGHT": sizes.transmittance[1],
        "TRANSMITTANCE_NODES": TRANSMITTANCE_NODES,
        "MULTIPLE_WIDTH": sizes.multiple[0], "MULTIPLE_HEIGHT": sizes.multiple[1], "MULTIPLE_MOMENTS": _MOMENTS,
        "MIE_PHASE_NODES": PHASE_NODES, "IRRADIANCE_SIZE": sizes.multiple[1],
        "MS_GROUND_DIRECTIONS": sizes.ground_directions, "MS_SKY_DIRECTIONS": sizes.sky_directions,
        "MS_AZIMUTHS": sizes.azimuths, "MS_STEPS": sizes.steps,
        # As Python forms them: float64 products rounded once to float32.
        "MS_AZIMUTH_STEP": float_literal(math.pi / sizes.azimuths),
        "MS_AZIMUTH_WEIGHT": float_literal(2.0 * math.pi / sizes.azimuths),
    }
    return "".join(f"#define {k} {v}\n" for k, v in values.items())
