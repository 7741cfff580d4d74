"""Colour error of exporting a spectral atmosphere in three channels: ΔE2000 per sky view.

The GLSL shaders, the viewer and the engine exports take three channels; a spectral atmosphere
reaches them through :func:`atmos.rgb_atmosphere`, which samples it at 680, 550 and 440 nm as
Bruneton's model does in its three-wavelength mode. How far is the three-channel render from
the colour of the spectral one?

* the reference: ``atmos.preset("earth_full", wavelengths=W)`` at the 16 wavelengths W = 0.40,
  0.42, …, 0.70 µm, lit by the sun above the atmosphere, ``sun_intensity =
  atmos.solar_irradiance(W)`` [W m⁻² nm⁻¹], rendered in JAX at N = 16 channels and taken to
  linear sRGB by :func:`atmos.spectrum_to_rgb`;
* the export: ``atmos.rgb_atmosphere(reference, light="colour")``, rendered in JAX at its three
  channels. Its sun is ``spectrum_to_rgb`` of the solar spectrum (the sun's own colour, in the
  reference's units), so that light that crosses the atmosphere unchanged keeps the reference's
  white balance; the other per-channel rows (ozone, albedo) are the spectrum's values
  interpolated at 680/550/440 nm, Rayleigh and Mie the renderer's own at those wavelengths;
* the views (64×36 pixels, 16×8 midpoint steps): the ``ground`` example (mid-morning sky, 2 m
  up), the ``sunset`` example, an all-sky fisheye from the ground with the sun 10° up, and the
  ``space`` example (the planet from 21 896 km), each with earth_full's aerosol and with an
  Ångström exponent of 1.3 (the spectral aerosol the shaders take through ``u_angstrom_exponent``);
  single scattering, and the ground view with multiple scattering too.

Both images go to CIE XYZ (sRGB's matrix) and are scaled by one factor per view, the reference's
largest Y to 1 (L* = 100, white point D65), before CIE L*a*b* and ΔE2000 (``colour.delta_E``,
"CIE 2000") per pixel. The table gives the median, 95th percentile and maximum over each view's
pixels that see light (the fisheye's corners do not), and the last row the same over every
pixel of every view.

    python benchmarks/spectral_export.py            # about a minute on 2 cores
    python benchmarks/spectral_export.py --smoke    # 16×9 pixels, two views
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import colour
import numpy as np
from _machine import git_revision

import atmos

WAVELENGTHS = np.round(np.linspace(0.40, 0.70, 16), 6)  # µm, 20 nm apart
ANGSTROM = 1.3


def views(width: int, height: int) -> dict[str, atmos.Scene]:
    """The sky views, each with earth_full's atmosphere (replaced per case below)."""
    fisheye = atmos.Scene(
        atmosphere=atmos.preset("earth_full"), sun_direction=[0.98, 0.0, 0.174],  # 10° above the horizon
        camera=atmos.Camera([0, 0, 6360.002], [0, 0, 6370.0], up=[0, 1, 0], fov_deg=180, width=width, height=height,
                            projection="fisheye"))
    return {
        "ground, mid-morning": atmos.example_scene("ground", width=width, height=height),
        "sunset": atmos.example_scene("sunset", width=width, height=height),
        "all-sky, sun 10° up": fisheye,
        "space": atmos.example_scene("space", width=width, height=height),
    }


def delta_e(reference_rgb: np.ndarray, other_rgb: np.ndarray) -> np.ndarray:
    """ΔE2000 per lit pixel of two linear sRGB images, both scaled so that the reference's largest Y is 1."""
    to_xyz = np.linalg.inv(colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB)
    reference, other = reference_rgb.reshape(-1, 3) @ to_xyz.T, other_rgb.reshape(-1, 3) @ to_xyz.T
    lit = reference[:, 1] > 1e-9 * reference[:, 1].max()
    scale = 1.0 / reference[lit, 1].max()
    return np.asarray(colour.delta_E(colour.XYZ_to_Lab(reference[lit] * scale), colour.XYZ_to_Lab(other[lit] * scale),
                                     method="CIE 2000"))


def cases(width: int, height: int, smoke: bool):
    """(name, spectral scene, scattering) of every row."""
    sun = atmos.solar_irradiance(WAVELENGTHS)
    atmospheres = {"": atmos.preset("earth_full", wavelengths=WAVELENGTHS, sun_intensity=sun),
                   f", α = {ANGSTROM}": atmos.preset("earth_full", wavelengths=WAVELENGTHS, sun_intensity=sun,
                                                      angstrom_exponent=ANGSTROM)}
    scenes = views(width, height)
    if smoke:
        scenes = {k: scenes[k] for k in ("ground, mid-morning", "sunset")}
        atmospheres = {"": atmospheres[""]}
    for label, atmosphere in atmospheres.items():
        for view, scene in scenes.items():
            yield f"{view}{label}", scene.replace(atmosphere=atmosphere), "single"
    if not smoke:
        for label, atmosphere in atmospheres.items():
            scene = scenes["ground, mid-morning"].replace(atmosphere=atmosphere)
            yield f"ground, mid-morning{label}, multiple scattering", scene, "multiple"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="16×9 pixels, two views (a quick check that it runs)")
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore", colour.utilities.ColourRuntimeWarning)
    width, height = (16, 9) if args.smoke else (64, 36)
    print(f"# atmos {atmos.__version__} spectral export colour error, colour-science {colour.__version__}, "
          f"python {platform.python_version()}, git {git_revision()}")
    print(f"# earth_full at {len(WAVELENGTHS)} wavelengths {WAVELENGTHS[0]:g}–{WAVELENGTHS[-1]:g} µm, sun = "
          "atmos.solar_irradiance, spectrum_to_rgb (sRGB) vs atmos.rgb_atmosphere(light='colour') at 680/550/440 nm; "
          f"{width}×{height} pixels, 16×8 midpoint steps; ΔE2000, reference max Y = 1, white point D65")
    rgb_sun = atmos.rgb_atmosphere(atmos.preset("earth_full", wavelengths=WAVELENGTHS,
                                                sun_intensity=atmos.solar_irradiance(WAVELENGTHS)), light="colour")
    print(f"# the three-channel sun (spectrum_to_rgb of the solar spectrum): "
          f"{', '.join(f'{v:.2f}' for v in rgb_sun.sun_intensity)}")
    print()
    print("| view | pixels | median ΔE | p95 ΔE | max ΔE |")
    print("|:---|---:|---:|---:|---:|")
    every, start = [], time.perf_counter()
    for name, scene, scattering in cases(width, height, args.smoke):
        spectral = np.asarray(atmos.render(scene.atmosphere, scene.camera, scene.sun_direction, view_steps=16,
                                           sun_steps=8, scattering=scattering))
        reference = np.asarray(atmos.spectrum_to_rgb(spectral.astype(np.float64), WAVELENGTHS))
        rgb = atmos.rgb_atmosphere(scene.atmosphere, light="colour")
        three = np.asarray(atmos.render(rgb, scene.camera, scene.sun_direction, view_steps=16, sun_steps=8,
                                        scattering=scattering), dtype=np.float64)
        errors = delta_e(reference, three)
        every.append(errors)
        print(f"| {name} | {errors.size} | {np.median(errors):.2f} | {np.percentile(errors, 95):.2f} | "
              f"{errors.max():.2f} |", flush=True)
    every = np.concatenate(every)
    print(f"| every view | {every.size} | {np.median(every):.2f} | {np.percentile(every, 95):.2f} | "
          f"{every.max():.2f} |")
    print()
    print(f"# {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
