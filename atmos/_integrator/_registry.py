"""The quadratures by name: the API, scenes, the CLI and batch manifests say
``quadrature="gauss"``, and the renderer turns the name into its scheme here (like colour's
``SD_TO_XYZ_METHODS``). A new scheme is a subclass of
:class:`atmos._integrator._quadrature.AbstractQuadrature` added to
:data:`QUADRATURE_SCHEMES`; its name then appears in :data:`QUADRATURES`."""

from __future__ import annotations

from types import MappingProxyType

from ._gauss import Gauss
from ._midpoint import Midpoint
from ._quadrature import AbstractQuadrature

#: Each quadrature's class by name, the default first (read-only).
QUADRATURE_SCHEMES: MappingProxyType[str, type[AbstractQuadrature]] = MappingProxyType(
    {scheme.name: scheme for scheme in (Midpoint, Gauss)})

#: Quadrature names accepted by ``quadrature=``; the first is the default.
QUADRATURES = tuple(QUADRATURE_SCHEMES)


def quadrature_scheme(name: str, view_steps: int, sun_steps: int) -> AbstractQuadrature:
    """The scheme called ``name`` with these step counts.

    Raises
    ------
    ValueError
        Where ``name`` is not one of :data:`QUADRATURES`.

    Examples
    --------
    >>> quadrature_scheme("gauss", 10, 5)
    Gauss(view_steps=10, sun_steps=5)
    """
    if name not in QUADRATURE_SCHEMES:
        raise ValueError(f"quadrature must be one of {QUADRATURES}, got {name!r}")
    return QUADRATURE_SCHEMES[name](view_steps, sun_steps)


def glsl_scheme_index(name: str) -> int:
    """The ``ATMOS_QUADRATURE`` value that selects the quadrature ``name`` in the shaders.

    Examples
    --------
    >>> [glsl_scheme_index(name) for name in QUADRATURES]
    [0, 1]
    """
    if name not in QUADRATURE_SCHEMES:
        raise ValueError(f"quadrature must be one of {QUADRATURES}, got {name!r}")
    return QUADRATURE_SCHEMES[name].glsl_scheme
