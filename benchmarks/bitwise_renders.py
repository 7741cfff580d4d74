"""Renders and Jacobians saved on one commit and compared, bit for bit, on another.

A refactor of the integrator is meant to leave every render bit for bit what it was (issue 21);
one that changes the compiled program's structure can move the rounding by an ulp even where the
arithmetic is "the same" (XLA fuses and vectorises a different program differently). This saves
a catalogue of renders — ``earth`` and ``earth_full``, a ground and a space view (8×6), both
schemes, single and multiple scattering, float32 and float64, and each single-scattering view's
Jacobian with respect to ``K_O`` and ``H_R`` (``jax.jit(jax.jacfwd(...))``) — to an ``.npz`` and, on the other
commit, compares them: a table of the cases that differ and by how much (largest relative
difference), and their count.

    python benchmarks/bitwise_renders.py save before.npz      # on the old commit
    python benchmarks/bitwise_renders.py compare before.npz   # on the new one
    python benchmarks/bitwise_renders.py save x.npz --smoke   # one float32 render, no Jacobian

Bits are those of this machine's XLA build and CPU: compare files written on the same machine.
"""

from __future__ import annotations

import argparse
import itertools
import sys

import jax
import jax.numpy as jnp
import numpy as np

import atmos
from atmos.internal import float_dtype

VIEWS = {
    "ground": dict(position=[0.0, 0.0, 6360.5], look_at=[0.0, 1.0, 6360.75], up=[0, 0, 1], fov_deg=80),
    "space": dict(position=[0.0, -9000.0, 6000.0], look_at=[0.0, 0.0, 6400.0], up=[0, 0, 1], fov_deg=30),
}
SUN = [0.2, 0.6, 0.4]


#: The smoke run's one case: a float32 gauss render of earth_full (ozone, a lit ground) from the ground.
SMOKE_CASE = (False, "earth_full", "ground", "gauss", "single")


def cases(smoke: bool):
    """``(name, x64, preset, view, quadrature, scattering)`` of the catalogue."""
    for case in itertools.product((False, True), ("earth", "earth_full"), VIEWS, ("gauss", "midpoint"), ("single", "multiple")):
        x64, preset, view, quadrature, scattering = case
        if smoke and case != SMOKE_CASE:
            continue
        if scattering == "multiple" and (view == "space" or x64):
            continue  # the tables' programs are the slow part; one view in float32 covers them
        yield "-".join(map(str, case)), *case


def jacobian(atm, camera, quadrature) -> np.ndarray:
    """The render's summed radiance differentiated with respect to K_O and H_R, flattened."""
    def radiance_sum(K_O, H_R):
        return atmos.render(atm.replace(K_O=K_O, H_R=H_R), camera, SUN, quadrature=quadrature).sum()

    dtype = float_dtype()
    jac = jax.jit(jax.jacfwd(radiance_sum, argnums=(0, 1)))(jnp.asarray(atm.K_O, dtype), jnp.asarray(atm.H_R, dtype))
    return np.concatenate([np.ravel(np.asarray(v)) for v in jac])


def renders(smoke: bool = False) -> dict[str, np.ndarray]:
    """Every case's render, and each single-scattering case's Jacobian (name + ``-jac``; not
    in the smoke run, whose one render checks the script)."""
    out = {}
    for name, x64, preset, view, quadrature, scattering in cases(smoke):
        with jax.enable_x64(x64):
            atm = atmos.preset(preset)
            camera = atmos.Camera(width=8, height=6, **VIEWS[view])
            out[name] = np.asarray(atmos.render(atm, camera, SUN, quadrature=quadrature, scattering=scattering))
            if scattering == "single" and not smoke:
                out[f"{name}-jac"] = jacobian(atm, camera, quadrature)
    return out


def differences(saved: dict[str, np.ndarray], now: dict[str, np.ndarray]) -> dict[str, float]:
    """Each case whose arrays are not identical → its largest relative difference (inf for a
    case missing from either side or of another shape)."""
    found = {}
    for name in sorted(set(saved) | set(now)):
        a, b = saved.get(name), now.get(name)
        if a is None or b is None or a.shape != b.shape:
            found[name] = float("inf")
        elif not np.array_equal(a, b):
            found[name] = float(np.max(np.abs(a - b) / np.maximum(np.abs(a), np.finfo(a.dtype).tiny)))
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=("save", "compare"))
    parser.add_argument("path", help="the .npz to write (save) or to compare against (compare)")
    parser.add_argument("--smoke", action="store_true", help="one float32 render, no Jacobian (checks the script)")
    args = parser.parse_args(argv)
    now = renders(args.smoke)
    print(f"# atmos {atmos.__version__} bitwise renders{' (--smoke)' if args.smoke else ''}: {len(now)} arrays")
    if args.mode == "save":
        np.savez(args.path, **now)
        print(f"saved {len(now)} arrays to {args.path}")
        return 0
    with np.load(args.path) as file:
        saved = {name: file[name] for name in file.files}
    found = differences(saved, now)
    print()
    print("| case | largest relative difference |")
    print("|---|---:|")
    for name, value in found.items():
        print(f"| {name} | {value:.3g} |")
    print(f"\ncompared {len(set(saved) | set(now))}, different {len(found)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
