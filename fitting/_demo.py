"""The fitting half of ``atmos demo``: render a target, fit it from the ``earth`` preset,
report, and save the fitted parameters — the whole pipeline with no input files."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

import atmos

from ._report import write_report
from ._solve import fit

#: The demo's "unknown" atmosphere: Earth-like, deliberately off the preset.
DEMO_TRUTH = {"K_R": 1.15, "K_M": 0.7, "H_R": 8.5 / 8.0, "H_M": 1.4 / 1.2}


def fit_demo(out: Path, size: int = 48) -> int:
    """Fit a synthetic limb view; print the table with the truth; returns 0 on success."""
    earth = atmos.preset("earth")
    truth = earth.replace(**{k: f * float(getattr(earth, k)) for k, f in DEMO_TRUTH.items()}, g=0.8)
    R = float(earth.planet_radius)
    dip = np.arccos(R / (R + 800.0))
    position = np.array([0.0, 0.0, R + 800.0])
    camera = atmos.Camera(position, position + 1000 * np.array([0, np.cos(dip), -np.sin(dip)]), [0, 0, 1], 30.0, size, size)
    scene = atmos.Scene(truth, camera, [0.0, 0.4, 1.0])
    with jax.enable_x64(True):
        target = np.asarray(scene.render())
    atmos.write_image(out / "fit_target.exr", target, scene=scene)
    result = fit(target, camera, scene.sun_direction, earth)
    result.to_json(out / "fitted.json")
    summary = write_report(out / "fit_report", result, scene, target)
    print(f"fit: {size}×{size} limb view, five parameters from the earth preset: "
          f"{'converged' if result.success else 'NOT converged'} in {result.steps} steps, {result.seconds:.1f} s")
    print(f"{'parameter':<10} {'truth':>12} {'fitted':>12} {'1σ':>10}")
    for key, value, sigma in zip(result.labels, result.values, result.uncertainty):
        print(f"{key:<10} {float(getattr(truth, key)):>12.6g} {value:>12.6g} {sigma:>10.2g}")
    print(f"fit: wrote {out / 'fitted.json'} and {out / 'fit_report' / 'report.png'} "
          f"(ΔE2000 mean {summary['delta_e_2000']['mean']:.2g})")
    return 0 if result.success else 1
