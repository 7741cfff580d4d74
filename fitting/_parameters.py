"""Free parameters as one flat unconstrained vector, derived from the schema.

Each free schema key contributes its components (1 or 3); its row's ``transform`` maps the
physical value to an unconstrained one (log for positive values, a scaled tanh for g), so no
optimiser step can leave the valid domain. The one extra name, ``exposure``, is a free global
scale of the rendered image (the nuisance parameter a photograph needs), log-transformed.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

import atmos
from atmos import ParameterError

__all__ = ["FreeParameters", "EXPOSURE", "DEFAULT_FREE"]

EXPOSURE = "exposure"
DEFAULT_FREE = ("K_R", "K_M", "g", "H_R", "H_M")


class FreeParameters(eqx.Module):
    """Which parameters a fit moves, and the map between them and a flat vector ``u``.

    Parameters
    ----------
    names
        Schema keys, optionally with ``"exposure"``; order is kept.
    """

    names: tuple[str, ...] = eqx.field(static=True)

    def __init__(self, names):
        if isinstance(names, str):
            names = tuple(n.strip() for n in names.split(",") if n.strip())
        names = tuple(names)
        if not names:
            raise ParameterError("free", "must name at least one parameter")
        for name in names:
            if name != EXPOSURE:
                atmos.parameter(name)  # raises ParameterError naming an unknown key
        if len(set(names)) != len(names):
            raise ParameterError("free", f"names a parameter twice: {', '.join(names)}")
        self.names = names

    def _rows(self):
        return [(name, None if name == EXPOSURE else atmos.parameter(name)) for name in self.names]

    @property
    def labels(self) -> tuple[str, ...]:
        """One label per component of ``u``: ``K_R``, ``sun_intensity[0]``, …"""
        out = []
        for name, p in self._rows():
            size = 1 if p is None else p.size
            out.extend([name] if size == 1 and (p is None or p.shape == ()) else [f"{name}[{k}]" for k in range(size)])
        return tuple(out)

    @property
    def size(self) -> int:
        """Length of ``u``."""
        return len(self.labels)

    def to_unconstrained(self, atmosphere: atmos.Atmosphere, exposure: float = 1.0) -> Float[Array, " n"]:
        """``u`` for the given physical values."""
        pieces = []
        for name, p in self._rows():
            if p is None:
                pieces.append(jnp.log(jnp.atleast_1d(jnp.asarray(exposure, dtype=float))))
            else:
                x = jnp.asarray(getattr(atmosphere, name), dtype=float)
                if p.transform == "log" and np.any(np.asarray(x) <= (p.lower or 0.0)):
                    raise ParameterError(name, "must be > 0 to be fitted (a log reparameterisation cannot start at 0)")
                pieces.append(jnp.atleast_1d(p.to_unconstrained(x)))
        return jnp.concatenate(pieces)

    def from_unconstrained(self, u: Float[Array, " n"], base: atmos.Atmosphere):
        """``(atmosphere, exposure)`` with the free components of ``base`` replaced from ``u``."""
        fields = {k: getattr(base, k) for k in atmos.PARAMETER_KEYS}
        exposure = jnp.asarray(1.0, dtype=u.dtype)
        start = 0
        for name, p in self._rows():
            size = 1 if p is None else p.size
            piece = u[start : start + size]
            start += size
            if p is None:
                exposure = jnp.exp(piece[0])
            else:
                value = p.from_unconstrained(piece)
                fields[name] = value[0] if p.shape == () else value
        return eqx.tree_at(
            lambda a: [getattr(a, k) for k in self.names if k != EXPOSURE],
            base,
            [fields[k] for k in self.names if k != EXPOSURE],
        ), exposure

    def physical(self, u: Float[Array, " n"], base: atmos.Atmosphere) -> Float[Array, " n"]:
        """The free physical values for ``u`` as one flat vector (same order as ``labels``)."""
        atmosphere, exposure = self.from_unconstrained(u, base)
        pieces = [jnp.atleast_1d(exposure if n == EXPOSURE else getattr(atmosphere, n)) for n in self.names]
        return jnp.concatenate(pieces)
