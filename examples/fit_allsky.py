"""Fit an all-sky camera frame: a 180° equidistant fisheye looking at the zenith.

All-sky cameras (meteor, cloud and aurora networks) see the whole sky at once: every
scattering angle from the sun to its antisolar point, which is what pins down the aerosol's
phase function. The frame here is ``data_synthetic/reference_images``' Preetham sky
(turbidity 3, sun 30° up; a model atmos did not write), its scene file giving the fisheye
camera and the sun. ``fitting.auto_mask`` drops what is no sky — outside the image circle,
below the horizon, the sun's disc and bloom, clipped pixels — and the report shows why each
pixel went.

    python examples/fit_allsky.py [--image NAME] [--out atmos-examples/allsky]
"""

import argparse
from pathlib import Path

import numpy as np

import atmos
import fitting
from fitting._report import write_report

REFERENCE = Path(__file__).resolve().parents[1] / "data_synthetic" / "reference_images"


def main(argv: list[str] | None = None) -> fitting.FitResult:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None); return the fit."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", default="fisheye_T3_sun30_allsky", help="a reference image name")
    parser.add_argument("--out", type=Path, default=Path("atmos-examples/allsky"), help="output folder")
    parser.add_argument("--max-steps", type=int, default=100, help="solver iteration limit")
    parser.add_argument("--quadrature", default=None, help="override the scene's quadrature")
    args = parser.parse_args(argv)

    target, _ = atmos.read_image(REFERENCE / f"{args.image}.exr")
    scene = atmos.load_scene(REFERENCE / f"{args.image}.scene.json")
    camera = scene.camera
    print(f"{args.image}: {camera.projection} {camera.fov_deg:g}°, {camera.width}×{camera.height}; "
          f"sun {np.degrees(np.arcsin(scene.sun_direction[2])):.0f}° up")
    masks = fitting.auto_mask(target, camera, scene.sun_direction, scene.atmosphere)
    print(masks.summary())
    result = fitting.fit(
        target, camera, scene.sun_direction, scene.atmosphere,
        free=("K_R", "K_M", "g", "H_M", "exposure", "white_balance"), mask=masks.mask,
        quadrature=args.quadrature or scene.quadrature, max_steps=args.max_steps, rtol=1e-6, atol=1e-6,
    )
    fitted = masks.mask
    rel_rms = np.sqrt(np.mean((result.prediction[fitted] - target[fitted]) ** 2) / np.mean(target[fitted] ** 2))
    print(f"{'converged' if result.success else 'NOT converged'} in {result.steps} steps ({result.seconds:.1f} s); "
          f"relative RMS residual {100 * rel_rms:.1f}%")
    print(result.table())
    args.out.mkdir(parents=True, exist_ok=True)
    result.to_json(args.out / "fitted.json")
    write_report(args.out / "report", result, scene, target, mask=masks)
    print(f"wrote {args.out / 'fitted.json'} and {args.out / 'report' / 'report.png'}")
    return result


if __name__ == "__main__":
    main()
