"""Render the synthetic fitting targets in this folder.

Each target NAME comes as three files:

* ``NAME.exr``: the linear radiance (float32), rendered in float64 at 16×8 steps (the fit's
  own quadrature), with its true scene in the header;
* ``NAME.truth.json``: the true atmosphere;
* ``NAME.scene.json``: camera, sun and a *starting* atmosphere for a fit — the truth with
  K_R, K_M, g, H_R and H_M replaced by the ``earth`` preset's values (scaled for the
  non-Earth planets), so ``atmos fit NAME.exr --scene NAME.scene.json`` has work to do.

Run from anywhere: ``python data_synthetic/make_targets.py`` (a few seconds).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

import atmos

SIZE = 64
FIT_KEYS = ("K_R", "K_M", "g", "H_R", "H_M")
HERE = Path(__file__).resolve().parent


def _look(position, direction, up, fov_deg=40.0):
    position = np.asarray(position, float)
    return atmos.Camera(position, position + 1000.0 * np.asarray(direction, float), up, fov_deg, SIZE, SIZE)


def targets() -> dict[str, tuple[atmos.Atmosphere, atmos.Camera, list[float]]]:
    """name → (true atmosphere, camera, sun direction)."""
    earth = atmos.preset("earth")
    R = float(earth.planet_radius)
    dip = np.arccos(R / (R + 800.0))  # the horizon seen from 800 km
    limb = _look([0, 0, R + 800.0], [0, np.cos(dip), -np.sin(dip)], [0, 0, 1], 30.0)
    disc = atmos.Camera([0, 0, 21896.0], [0, 0, 0], [0, 1, 0], 45.0, SIZE, SIZE)
    ground = _look([0, 0, R + 0.002], [0, 1.0, 0.35], [0, 0, 1], 70.0)
    mars = atmos.Atmosphere(
        planet_radius=3390.0, atmosphere_radius=3470.0, K_R=2.0e-6, K_M=1.5e-4, g=0.65, H_R=11.1, H_M=9.0,
        wavelengths=earth.wavelengths, sun_intensity=[8.6, 8.6, 8.6], surface_color=[0.08, 0.04, 0.02],
    )
    mars_disc = atmos.Camera([0, 0, 3 * 3390.0], [0, 0, 0], [0, 1, 0], 45.0, SIZE, SIZE)
    oneil = atmos.preset("oneil")
    oneil_disc = atmos.Camera([0, 0, 30.0], [0, 0, 0], [0, 1, 0], 45.0, SIZE, SIZE)
    K_R, K_M = float(earth.K_R), float(earth.K_M)
    # Earth-like truths deliberately off the preset, so a fit from the preset has work to do.
    return {
        "earth_limb_noon": (earth.replace(K_R=1.15 * K_R, K_M=0.7 * K_M, g=0.8, H_R=8.5, H_M=1.4), limb, [0.0, 0.4, 1.0]),
        "terminator_dusk": (earth.replace(K_R=0.9 * K_R, K_M=1.3 * K_M, g=0.7, H_R=7.5, H_M=1.0), disc, [1.0, 0.0, 0.15]),
        "sunset_ground": (earth.replace(K_R=1.1 * K_R, K_M=1.5 * K_M, g=0.8, H_R=8.2, H_M=1.3), ground, [0.0, 1.0, 0.03]),
        "hazy": (earth.replace(K_M=8 * float(earth.K_M), g=0.9, H_M=2.0), ground, [0.3, 0.8, 0.5]),
        "mars_thin": (mars, mars_disc, [1.0, 0.3, 0.5]),
        "oneil": (oneil, oneil_disc, [1.0, 0.3, 0.5]),
    }


def starting_atmosphere(truth: atmos.Atmosphere) -> atmos.Atmosphere:
    """The truth with the five fit parameters at earth-preset values (scale heights scaled
    with the atmosphere's thickness)."""
    earth = atmos.preset("earth")
    scale = (float(truth.atmosphere_radius) - float(truth.planet_radius)) / 60.0
    start = {k: float(getattr(earth, k)) for k in FIT_KEYS}
    start["H_R"] *= scale
    start["H_M"] *= scale
    if float(truth.planet_radius) < 100:  # the oneil preset: K per its length unit
        start["K_R"] /= scale
        start["K_M"] /= scale
    return truth.replace(**start)


def main() -> None:
    for name, (truth, camera, sun) in targets().items():
        scene = atmos.Scene(truth, camera, sun)
        with jax.enable_x64(True):
            radiance = np.asarray(scene.render())
        atmos.write_image(HERE / f"{name}.exr", radiance, scene=scene)
        truth.to_json(HERE / f"{name}.truth.json")
        scene.replace(atmosphere=starting_atmosphere(truth)).to_json(HERE / f"{name}.scene.json")
        print(f"{name:>16}: max radiance {radiance.max():.3g}, mean {radiance.mean():.3g}")


if __name__ == "__main__":
    main()
