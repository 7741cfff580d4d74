r"""The atmosphere as the integrator takes it (:class:`Medium`, with its static
:class:`Physics`), heights for the densities :math:`\rho_c = e^{-h/H_c}`, and the unrolled sum
over samples that both quadratures use."""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._atmosphere import _is_traced
from .._errors import ParameterError
from .._schema import MIE_REFERENCE_WAVELENGTH, PARAMETER_KEYS
from ._geometry import safe_sqrt
from ._phase import phase_function


def _sum_samples(n: int, sample, init):
    """``sum(sample(k) for k in range(n))`` for a pytree-valued ``sample``, as a loop unrolled
    by 4 (on CPU faster than straight-line code, whose size also makes derivatives slow to
    compile and run)."""
    return jax.lax.fori_loop(0, n, lambda k, acc: jax.tree.map(jnp.add, acc, sample(k)), init, unroll=min(n, 4))


def _altitude(q, R_p):
    """Height :math:`r - R_p` from :math:`q = r^2 - R_p^2`, without the cancellation of
    ``sqrt(r²) − R_p`` (float32 resolves r at Earth radius only to 0.5 m)."""
    # safe_sqrt: r = 0 (a line through the centre, at its closest approach) has a finite
    # derivative too.
    return q / (safe_sqrt(R_p * R_p + q) + R_p)


def _height(q, R_p):
    """The height of a sample for its density: :func:`_altitude`, but at least 0. Rounding
    can put a sample a little below the surface (a ray from a camera far away, whose start
    point carries the rounding of its distance, or a sample next to a ray's ground hit),
    where ``exp(−h/H)`` would exceed 1 and overflow for a small ``H``; the planet is
    opaque, so no density is larger than the surface's."""
    return jnp.maximum(_altitude(q, R_p), 0.0)


def _ozone_density(h, ozone_height, ozone_half_width):
    r"""The ozone layer's tent profile :math:`\rho_O = \max(0, 1 - |h - h_O|/w_O)`
    (Bruneton 2017's two linear layers: 0 at :math:`h_O \pm w_O`, 1 at the peak)."""
    return jnp.maximum(1.0 - jnp.abs(h - ozone_height) / ozone_half_width, 0.0)


class Physics(NamedTuple):
    """Which optional terms a ray integrates (static: each choice compiles its own program).

    An atmosphere known to have no absorption (``K_MA = 0``, ``K_O = 0``), a black ground
    (``surface_albedo = 0``), a grey aerosol (``angstrom_exponent = 0``) or one Mie lobe
    (``g2_weight = 0``) skips those terms, costing and rendering exactly what it did before
    they existed; anything traced (a fit, a gradient) must integrate them all.

    Examples
    --------
    :meth:`Medium.of` picks them from the atmosphere: earth has neither ozone nor a lit
    ground, earth_full both; a free parameter (a fit's) needs its term whatever its value.

    >>> import atmos
    >>> from atmos.internal import Medium
    >>> Medium.of(atmos.preset("earth")).physics
    Physics(absorbing=False, lit_ground=False, spectral_aerosol=False, two_lobes=False)
    >>> Medium.of(atmos.preset("earth_full")).physics
    Physics(absorbing=True, lit_ground=True, spectral_aerosol=False, two_lobes=False)
    >>> Medium.of(atmos.preset("earth"), free=("surface_albedo", "angstrom_exponent")).physics
    Physics(absorbing=False, lit_ground=True, spectral_aerosol=True, two_lobes=False)
    """

    absorbing: bool = True
    lit_ground: bool = True
    spectral_aerosol: bool = True
    two_lobes: bool = True


#: Every optional term on (absorption, the lit ground, the aerosol's Ångström exponent, the
#: second Mie lobe): what a traced or unknown atmosphere must integrate.
FULL_PHYSICS = Physics()


def float_dtype():
    """The working float type: float64 under jax_enable_x64, else float32.

    Examples
    --------
    >>> import jax
    >>> from atmos.internal import float_dtype
    >>> float_dtype().__name__
    'float32'
    >>> with jax.enable_x64(True):
    ...     float_dtype().__name__
    'float64'
    """
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


def _physics_needed(atmosphere, free=()) -> Physics:
    """The optional terms an atmosphere needs: absorption unless ``K_MA`` and ``K_O`` are
    known zeros, the lit ground unless ``surface_albedo`` is. A traced value, or a key in
    ``free`` (a fit's free parameters), may be anything and needs its term."""
    def needed(*keys):
        return any(key in free or _is_traced(getattr(atmosphere, key)) or np.any(np.asarray(getattr(atmosphere, key)) != 0)
                   for key in keys)

    return Physics(absorbing=needed("K_MA", "K_O"), lit_ground=needed("surface_albedo"),
                   spectral_aerosol=needed("angstrom_exponent"), two_lobes=needed("g2_weight"))


class Medium(eqx.Module):
    r"""An atmosphere as the integrator takes it: every parameter of the schema as an array
    of the working precision, and the optional terms it integrates.

    Build one with :meth:`of` from an :class:`atmos.Atmosphere`. It is a pytree whose
    leaves are the arrays (``jax.jvp`` and ``jax.jacfwd`` differentiate with respect to
    them; a tangent is a :class:`Medium` of tangents) and whose :class:`Physics` is static.
    Besides the parameters (``medium["K_R"]``) it gives what one ray's integrals use: the
    spheres, the density profiles and the coefficients that multiply their density lengths
    — per-channel Rayleigh scattering (also its extinction)
    :math:`\beta_R = 4\pi K_R/\lambda^4`, Mie scattering :math:`\beta_M = 4\pi K_M` and
    extinction :math:`4\pi(K_M + K_{MA})`, ozone absorption :math:`\beta_O = 4\pi K_O`.

    Without absorption (``physics.absorbing`` false) the components are (Rayleigh, Mie),
    with it (Rayleigh, Mie, ozone), so that an atmosphere without absorption costs, and
    renders bit for bit, what it did before absorption existed.

    Attributes
    ----------
    values
        Each key of :data:`atmos.PARAMETER_KEYS` → its value (shape ``()`` or ``(3,)``): a
        NumPy array where the atmosphere's value is concrete, else traced.
    physics
        The optional terms integrated (:class:`Physics`, static).

    Examples
    --------
    >>> import atmos, jax.numpy as jnp
    >>> from atmos.internal import Medium
    >>> medium = Medium.of(atmos.preset("earth"), jnp.float32)
    >>> medium.physics.absorbing, medium["H_R"].dtype
    (False, dtype('float32'))
    >>> [round(1e3 * float(b), 2) for b in medium.beta_R]  # 1e-3 km⁻¹, at 680, 550, 440 nm
    [5.8, 13.56, 33.1]
    """

    values: dict[str, jax.Array | np.ndarray]
    physics: Physics = eqx.field(static=True, default=FULL_PHYSICS)

    @classmethod
    def of(cls, atmosphere, dtype=None, free=()) -> Medium:
        """The medium of an atmosphere.

        Parameters
        ----------
        atmosphere
            An :class:`atmos.Atmosphere` (any field may be traced).
        dtype
            The arrays' float type; default the working precision (:func:`float_dtype`).
        free
            Names of parameters that may take any value (a fit's free parameters): like a
            traced value, each needs its optional term.

        Returns
        -------
        Medium
            With the optional terms the atmosphere needs: absorption unless ``K_MA`` and
            ``K_O`` are known zeros, the lit ground unless ``surface_albedo`` is.
        """
        dtype = np.dtype(float_dtype() if dtype is None else dtype)

        def convert(value):
            # Concrete values stay NumPy arrays, as the atmosphere's own fields: a jitted
            # program takes them as it took those, so that every render stays bit for bit
            # what it was (a jax.Array that a traced render captures compiles differently,
            # to a few ulps of its derivatives).
            return jnp.asarray(value, dtype=dtype) if _is_traced(value) else np.asarray(value, dtype=dtype)

        return cls({k: convert(getattr(atmosphere, k)) for k in PARAMETER_KEYS}, _physics_needed(atmosphere, free))

    def __getitem__(self, key: str) -> jax.Array:
        """The value of the schema key ``key``."""
        return self.values[key]

    def replace(self, **changes) -> Medium:
        """A copy with some values replaced (arrays of the working precision), the same physics."""
        unknown = sorted(set(changes) - set(self.values))
        if unknown:
            raise ParameterError(unknown[0], f"is not a parameter (known: {', '.join(PARAMETER_KEYS)})")
        return type(self)({**self.values, **changes}, self.physics)

    @property
    def absorbing(self) -> bool:
        """Whether the ozone layer and Mie absorption are integrated at all."""
        return self.physics.absorbing

    @property
    def R_p(self) -> jax.Array:
        """The planet's radius [km]."""
        return self.values["planet_radius"]

    @property
    def R_a(self) -> jax.Array:
        """The top of the atmosphere [km]."""
        return self.values["atmosphere_radius"]

    @property
    def H_R(self) -> jax.Array:
        """The Rayleigh scale height [km]."""
        return self.values["H_R"]

    @property
    def H_M(self) -> jax.Array:
        """The Mie scale height [km]."""
        return self.values["H_M"]

    @property
    def beta_R(self) -> jax.Array:
        """(3,) Rayleigh scattering and extinction 4π·K_R/λ⁴ [km⁻¹]."""
        return 4.0 * math.pi * (self.values["K_R"] * self.values["wavelengths"] ** -4.0)

    @property
    def aerosol_spectrum(self) -> jax.Array | float:
        r"""The aerosol's spectral factor :math:`(\lambda/0.55\,\mu m)^{-\alpha}` per channel
        (Ångström's law), or 1.0 for a grey aerosol (``physics.spectral_aerosol`` false)."""
        if not self.physics.spectral_aerosol:
            return 1.0
        return (self.values["wavelengths"] / MIE_REFERENCE_WAVELENGTH) ** -self.values["angstrom_exponent"]

    @property
    def K_M(self) -> jax.Array:
        """The Mie scattering constant at each channel's wavelength, K_M·(λ/0.55 µm)^−α
        [km⁻¹] (a scalar for a grey aerosol)."""
        return self.values["K_M"] * self.aerosol_spectrum if self.physics.spectral_aerosol else self.values["K_M"]

    @property
    def beta_M(self) -> jax.Array:
        """Mie scattering 4π·K_M(λ) [km⁻¹]."""
        return 4.0 * math.pi * self.K_M

    @property
    def beta_M_extinction(self) -> jax.Array:
        """Mie extinction 4π·(K_M + K_MA)(λ) [km⁻¹] (scattering alone without absorption)."""
        if not self.absorbing:
            return self.beta_M
        if not self.physics.spectral_aerosol:
            return 4.0 * math.pi * (self.values["K_M"] + self.values["K_MA"])
        return 4.0 * math.pi * ((self.values["K_M"] + self.values["K_MA"]) * self.aerosol_spectrum)

    def mie_phase(self, mu) -> jax.Array:
        r"""The Mie phase function :math:`F(\mu, g)`, or with a second lobe
        :math:`(1 - w)F(\mu, g) + wF(\mu, g_2)` (normalised to 4π like :func:`phase_function`)."""
        if not self.physics.two_lobes:
            return phase_function(mu, self.values["g"])
        w = self.values["g2_weight"]
        return (1.0 - w) * phase_function(mu, self.values["g"]) + w * phase_function(mu, self.values["g2"])

    @property
    def beta_O(self) -> jax.Array:
        """(3,) ozone absorption at the layer's peak, 4π·K_O [km⁻¹]."""
        return 4.0 * math.pi * self.values["K_O"]

    @property
    def components(self) -> int:
        """How many density profiles the integrals carry: 3 with ozone, else 2."""
        return 3 if self.absorbing else 2

    def densities(self, h) -> tuple:
        """Rayleigh, Mie (and ozone) densities at height ``h`` (≥ 0)."""
        rho = (jnp.exp(-h / self.H_R), jnp.exp(-h / self.H_M))
        if self.absorbing:
            rho += (_ozone_density(h, self.values["ozone_height"], self.values["ozone_half_width"]),)
        return rho

    def optical_depth(self, *depths):
        """Per-channel optical depth of the components' density lengths."""
        tau = self.beta_R * depths[0] + self.beta_M_extinction * depths[1]
        return tau + self.beta_O * depths[2] if self.absorbing else tau

    def scattering(self, rho_R, rho_M):
        """Per-channel scattering coefficient σ_s = β_R ρ_R + β_M ρ_M [km⁻¹]."""
        return self.beta_R * rho_R + self.beta_M * rho_M
