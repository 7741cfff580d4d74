"""Fit a measured sky: a spectroradiometer scan of Kider et al. (2014), 80 directions of absolute
spectral radiance.

A sky scan is radiance at directions, not pixels: ``atmos.read_sky_scan`` reads it as
``atmos.Rays`` from the site with the measured spectra at the bands asked. The fit starts from
the ``earth_full`` preset at those bands with the sun above the atmosphere (ASTM G-173's
extraterrestrial irradiance, so the model's radiance is absolute too and the fitted exposure is
the instrument's calibration error, near 1) and moves the aerosol — its amount K_M at 550 nm,
scale height H_M, asymmetry g and Ångström exponent α — the ground's albedo per band and the
exposure, with multiple scattering. Directions within 10° of the sun are left out (the aureole
through the instrument's field of view).

    python examples/fit_sky_scan.py [--scan 2013-09-24_0750] [--wavelengths 0.44,0.48,...]
                                    [--out atmos-examples/sky_scan]
"""

import argparse
import math
from pathlib import Path

import numpy as np

import atmos
import fitting
from fitting._report import write_report

SCANS = Path(__file__).resolve().parents[1] / "data_measured" / "kider2014"
BANDS = "0.44,0.48,0.52,0.56,0.60,0.64,0.68"
FREE = ("K_M", "g", "H_M", "angstrom_exponent", "surface_albedo", "exposure")


def main(argv: list[str] | None = None) -> fitting.FitResult:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None); return the fit."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scan", default="2013-09-24_0750", help="a scan in data_measured/kider2014 (no extension)")
    parser.add_argument("--wavelengths", default=BANDS, help="comma-separated bands [µm]")
    parser.add_argument("--max-steps", type=int, default=200, help="solver iteration limit")
    parser.add_argument("--out", type=Path, default=Path("atmos-examples/sky_scan"), help="output folder")
    args = parser.parse_args(argv)

    scan = atmos.read_sky_scan(SCANS / f"{args.scan}.csv", wavelengths=[float(w) for w in args.wavelengths.split(",")])
    print(f"{args.scan}: {len(scan.camera)} directions, {scan.wavelengths.size} bands "
          f"{1000 * scan.wavelengths.min():.0f}–{1000 * scan.wavelengths.max():.0f} nm, sun {scan.sun_elevation_deg:.1f}° up")
    start = atmos.preset("earth_full", wavelengths=scan.wavelengths,
                         sun_intensity=atmos.solar_irradiance(scan.wavelengths))
    mask = scan.sun_angle_deg > 10.0
    result = fitting.fit(scan.target, scan.camera, scan.sun_direction, start, free=FREE, mask=mask,
                         quadrature="gauss", scattering="multiple", max_steps=args.max_steps)
    ratio = np.asarray(result.prediction)[mask] / scan.target[mask]
    rel_rms = float(np.sqrt(np.mean((ratio - 1.0) ** 2)))
    atm = result.atmosphere
    H_M = float(atm.H_M)
    thickness = float(atm.atmosphere_radius) - float(atm.planet_radius)
    tau = 4 * math.pi * (float(atm.K_M) + float(atm.K_MA)) * H_M * (1 - math.exp(-thickness / H_M))
    print(f"{'converged' if result.success else 'NOT converged'} in {result.steps} steps ({result.seconds:.1f} s); "
          f"relative RMS residual {100 * rel_rms:.1f}%")
    print(f"aerosol optical depth at 550 nm {tau:.3f}, Ångström exponent {float(atm.angstrom_exponent):.2f}, "
          f"g {float(atm.g):.3f}, H_M {H_M:.2f} km; ground albedo {np.asarray(atm.surface_albedo).min():.3f}–"
          f"{np.asarray(atm.surface_albedo).max():.3f}; exposure {float(result.exposure):.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    result.to_json(args.out / "fitted.json")
    write_report(args.out / "report", result, None, scan.target, mask=mask)
    print(f"wrote {args.out / 'fitted.json'} and {args.out / 'report'}")
    return result


if __name__ == "__main__":
    main()
