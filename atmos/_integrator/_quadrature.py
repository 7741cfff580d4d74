"""What a quadrature of one ray is: :class:`AbstractQuadrature`, its step counts (static) and
the two integrals each scheme computes its own way.

Like optimistix's ``AbstractGaussNewton``, the abstract class fixes the fields and the
methods, and each concrete scheme (:class:`atmos._integrator._midpoint.Midpoint`,
:class:`atmos._integrator._gauss.Gauss`) fills them in; everything the schemes share (the
view segment, phase functions, the lit ground, the hand-written derivative's combination of
sums, multiple scattering) is in :mod:`atmos._integrator._ray`. Users pick a scheme by name
(``quadrature="gauss"``) through the registry in :mod:`atmos._integrator._registry`.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx

#: Most samples on a view or sun ray for any scheme: the loops' cost is linear in them.
MAX_STEPS = 4096


class AbstractQuadrature(eqx.Module):
    """A quadrature of the single-scattering integrals along one view ray.

    An instance carries only static configuration, so it is hashable and each one compiles
    its own program (it is a static argument of the jitted renderer and of the ray's
    ``custom_jvp``).

    Attributes
    ----------
    view_steps
        Samples (cells or nodes) on the view segment, 1 to :attr:`max_steps`.
    sun_steps
        Samples on each sun ray (and on each line depth), 1 to :attr:`max_steps`.
    name
        The scheme's name in :data:`atmos.QUADRATURES` (``quadrature=`` in the API, scenes,
        the CLI and batch manifests).
    glsl_scheme
        The value of the shader's ``ATMOS_QUADRATURE`` macro that selects the same scheme in
        ``atmos/glsl/integrals.glsl`` (``integrate_ray_with``).
    max_steps
        Most ``view_steps`` or ``sun_steps`` the scheme accepts.
    """

    view_steps: int = eqx.field(static=True)
    sun_steps: int = eqx.field(static=True)

    name: ClassVar[str]
    glsl_scheme: ClassVar[int]
    max_steps: ClassVar[int]

    @abc.abstractmethod
    def view_sums(self, geometry, medium, length, ends_on_ground, partials: bool = False) -> tuple:
        """The view segment's integrals.

        Parameters
        ----------
        geometry
            ``(b0, q0, b_sun0, mu, hit_atmosphere)`` of the segment start x_0
            (:func:`atmos._integrator._ray._ray_setup`): x_0·d [km], |x_0|² − R_p² [km²],
            x_0·s [km], d·s, and whether the ray meets the atmosphere.
        medium
            The atmosphere's :class:`atmos._integrator.Medium`.
        length
            The segment's length [km] (0 for a miss).
        ends_on_ground
            Whether the segment ends on the planet.
        partials
            Also return the sums the hand-written derivative combines (static).

        Returns
        -------
        tuple
            Each component's density length of the whole segment [km], the Rayleigh and
            Mie in-scattering sums ((3,) each, [km]) and, with ``partials``, ``SA_R, SA_M,
            SB_R, SB_M, dS_R/dH_R, dS_M/dH_R, dS_R/dH_M, dS_M/dH_M`` and the Rayleigh and
            Mie density lengths' H derivatives (see
            :func:`atmos._integrator._midpoint._view_midpoint`).
        """

    @abc.abstractmethod
    def sun_depths(self, medium, q, b_sun, lit, partials: bool = False) -> tuple:
        """Each component's density length [km] from a point to the top of the atmosphere
        towards the sun (0 where not ``lit``), as the scheme integrates it: the lit
        ground's sun ray.

        Parameters
        ----------
        medium
            The atmosphere's :class:`atmos._integrator.Medium`.
        q
            |x|² − R_p² of the point [km²].
        b_sun
            x·s [km].
        lit
            Whether the point is outside the planet's shadow.
        partials
            Also return the Rayleigh and Mie lengths' derivatives with respect to H_R and
            H_M, after the lengths (static).
        """
