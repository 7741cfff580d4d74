"""Colour error of a spectrum known at only a few wavelengths: ΔE2000 by sample set.

A renderer that samples N wavelengths shows a colour made from N numbers;
:func:`atmos.spectrum_to_rgb` makes it by taking the spectrum as linear between the samples
and constant beyond the outermost ones. How far is that from the colour of the whole spectrum?
For a few sky-like spectra (closed forms, 1 nm steps):

* ``D65``: CIE daylight, colour-science's table;
* ``blue sky``: D65 · (λ / 550 nm)⁻⁴, daylight scattered once by air;
* ``haze``: D65 · (λ / 550 nm)⁻¹·³, an Ångström exponent of aerosols;
* ``sun from space · λ⁻⁴``: ASTM G-173's sun above the atmosphere (:func:`atmos.solar_irradiance`,
  1 nm bands) · (λ / 550 nm)⁻⁴, the sky lit by the unreddened sun;
* ``sunset``: the same sun through 38 air masses (the horizon) of Rayleigh optical depth
  0.0088 λ⁻⁴·⁰⁵ (λ in µm) and 300 DU of ozone (:func:`atmos.ozone_cross_section`, 8.07e22
  molecules m⁻²);
* ``twilight zenith``: the sun · λ⁻⁴ through 20 air masses of that ozone alone (its Chappuis band
  is what keeps the zenith blue after sunset).

The reference colour is colour-science's 1 nm integral (``colour.sd_to_XYZ``, Σ S x̄ Δλ); each
sample set's is ``spectrum_to_rgb`` of the spectrum's values at its wavelengths, taken back to
CIE XYZ. Both are scaled by one factor, the reference's Y = 1 (L* = 100, white point D65),
before CIE L*a*b* and ΔE2000 (``colour.delta_E``). The samples are the spectrum's values at
their wavelengths. The second table gives each sample instead the spectrum's mean over a band
as wide as the set's spacing (as :func:`atmos.solar_irradiance`'s ``bandwidth`` gives the sun):
the sun's Fraunhofer lines then no longer alias into the 10 nm sets. The third repeats the
coarse sets with the spectrum cut to zero beyond the outermost samples (two zero samples
0.01 nm outside), the alternative that :func:`atmos.spectrum_to_rgb_matrix` does not take.

    python benchmarks/spectral_colour.py

It takes a second or two: no rendering, only integrals.
"""

from __future__ import annotations

import argparse
import platform
import warnings

import colour
import numpy as np
from _machine import git_revision

import atmos

OBSERVER = "CIE 1931 2 Degree Standard Observer"  # the one atmos.spectrum_to_rgb integrates
NM = np.arange(360.0, 831.0, 1.0)  # its table [nm]
#: Sample sets [nm]: the presets' three, then denser.
SAMPLE_SETS = {
    "3 (680, 550, 440)": np.array([680.0, 550.0, 440.0]),
    "7 (440–680 by 40)": np.arange(440.0, 681.0, 40.0),
    "16 (400–700 by 20)": np.arange(400.0, 701.0, 20.0),
    "24 (360–820 by 20)": np.arange(360.0, 821.0, 20.0),
    "48 (360–830 by 10)": np.arange(360.0, 831.0, 10.0),
}
OZONE_COLUMN = 300 * 2.687e20  # 300 Dobson units [molecules m⁻²]


def spectra() -> dict[str, np.ndarray]:
    """Each test spectrum on :data:`NM`."""
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(colour.SpectralShape(360, 830, 1))[NM]
    sun = atmos.solar_irradiance(NM / 1000, bandwidth=0.001)
    rayleigh = 0.0088 * (NM / 1000) ** -4.05
    ozone = atmos.ozone_cross_section(NM / 1000) * OZONE_COLUMN
    blue = (NM / 550) ** -4.0
    return {
        "D65": d65,
        "blue sky": d65 * blue,
        "haze": d65 * (NM / 550) ** -1.3,
        "sun from space · λ⁻⁴": sun * blue,
        "sunset": sun * np.exp(-38 * (rayleigh + ozone)),
        "twilight zenith": sun * blue * np.exp(-20 * ozone),
    }


def xyz_of_samples(spectrum: np.ndarray, nm: np.ndarray, mode: str = "point") -> np.ndarray:
    """CIE XYZ that ``spectrum_to_rgb`` gives from samples at ``nm``: the spectrum's values
    there (``point``), its means over bands as wide as the median spacing (``band``), or its
    values with zeros just beyond the outermost samples (``cut``)."""
    values = np.interp(nm, NM, spectrum)
    if mode == "band":
        width = np.median(np.diff(np.sort(nm)))
        values = np.array([np.interp(np.linspace(c - width / 2, c + width / 2, 401), NM, spectrum).mean()
                           for c in nm])
    if mode == "cut":  # zero just beyond the outermost samples, instead of holding them
        nm = np.concatenate([nm, [nm.min() - 0.01, nm.max() + 0.01]])
        values = np.concatenate([values, [0.0, 0.0]])
    rgb = atmos.spectrum_to_rgb(values, nm / 1000)
    return rgb @ np.linalg.inv(colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB).T


def delta_e(reference: np.ndarray, other: np.ndarray) -> float:
    scale = 1.0 / reference[1]
    return float(colour.delta_E(colour.XYZ_to_Lab(reference * scale), colour.XYZ_to_Lab(other * scale),
                                method="CIE 2000"))


def table(rows: dict[str, np.ndarray], mode: str) -> dict[str, list[float]]:
    cmfs = colour.MSDS_CMFS[OBSERVER]
    out = {}
    for name, nm in rows.items():
        out[name] = []
        for spectrum in spectra().values():
            sd = colour.SpectralDistribution(spectrum, NM)
            reference = colour.sd_to_XYZ(sd, cmfs, illuminant=colour.sd_ones(cmfs.shape), k=1,
                                         method="Integration") * 100  # colour divides by 100 when k is given
            out[name].append(delta_e(reference, xyz_of_samples(spectrum, nm, mode)))
    return out


def print_table(title: str, values: dict[str, list[float]]) -> None:
    names = list(spectra())
    print(f"## {title}")
    print()
    print("| samples [nm] | " + " | ".join(names) + " |")
    print("|:---|" + "|".join("---:" for _ in names) + "|")
    for row, errors in values.items():
        print(f"| {row} | " + " | ".join(f"{e:.2f}" for e in errors) + " |")
    print()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    warnings.simplefilter("ignore", colour.utilities.ColourRuntimeWarning)  # colour's alignment notices
    print(f"# atmos {atmos.__version__} spectral colour error, colour-science {colour.__version__}, "
          f"python {platform.python_version()}, git {git_revision()}")
    print("# ΔE2000 of N samples (linear between, held beyond) against the 1 nm integral; CIE 1931 2°, "
          "reference Y = 1, white point D65")
    print()
    chromaticity = {}
    cmfs = colour.MSDS_CMFS[OBSERVER]
    for name, spectrum in spectra().items():
        xyz = colour.sd_to_XYZ(colour.SpectralDistribution(spectrum, NM), cmfs,
                               illuminant=colour.sd_ones(cmfs.shape), k=1, method="Integration")
        chromaticity[name] = colour.XYZ_to_xy(xyz)
    print("# reference chromaticities (x, y): " + "; ".join(f"{n} ({xy[0]:.3f}, {xy[1]:.3f})"
                                                        for n, xy in chromaticity.items()))
    print()
    print_table("Values at the samples, held beyond the outermost (atmos.spectrum_to_rgb)", table(SAMPLE_SETS, "point"))
    print_table("Band means as wide as the spacing, held beyond", table(SAMPLE_SETS, "band"))
    coarse = {k: v for k, v in SAMPLE_SETS.items() if not k.startswith(("24", "48"))}
    print_table("Values, cut to zero beyond the outermost (not used; for comparison)", table(coarse, "cut"))


if __name__ == "__main__":
    main()
