"""Fit an HDR panorama and write the fitted sky back as an environment map.

An equirectangular HDR panorama (the kind a 360° camera or a bracketed photo sphere gives,
stored as EXR or Radiance HDR) holds the whole sphere: the sky above the horizon, the ground
below it, which ``fitting.auto_mask`` leaves out. The panorama here is
``data_synthetic/reference_images``' Preetham sky (turbidity 3, sun 30° up; not atmos's
model). After the fit, the fitted atmosphere is rendered on the same equirectangular camera
with the fitted exposure and white balance applied: an environment map (EXR, its scene in the
header) that Blender (World → Environment Texture; no rotation: our forward is Blender's +X),
Unity (Skybox/Panoramic) and Unreal (HDRI Backdrop) load as the sky — see docs/cameras.md.

    python examples/fit_panorama.py [--image NAME] [--out atmos-examples/panorama]
"""

import argparse
from pathlib import Path

import numpy as np

import atmos
import fitting

REFERENCE = Path(__file__).resolve().parents[1] / "data_synthetic" / "reference_images"


def main(argv: list[str] | None = None) -> fitting.FitResult:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None); return the fit."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", default="panorama_T3_sun30", help="a reference image name")
    parser.add_argument("--out", type=Path, default=Path("atmos-examples/panorama"), help="output folder")
    parser.add_argument("--max-steps", type=int, default=100, help="solver iteration limit")
    parser.add_argument("--quadrature", default=None, help="override the scene's quadrature")
    parser.add_argument("--env-width", type=int, default=512, help="width of the written environment map [px]")
    args = parser.parse_args(argv)

    target, _ = atmos.read_image(REFERENCE / f"{args.image}.exr")
    scene = atmos.load_scene(REFERENCE / f"{args.image}.scene.json")
    masks = fitting.auto_mask(target, scene.camera, scene.sun_direction, scene.atmosphere)
    print(masks.summary())
    quadrature = args.quadrature or scene.quadrature
    result = fitting.fit(
        target, scene.camera, scene.sun_direction, scene.atmosphere,
        free=("K_R", "K_M", "g", "H_M", "exposure", "white_balance"), mask=masks.mask,
        quadrature=quadrature, max_steps=args.max_steps, rtol=1e-6, atol=1e-6,
    )
    fitted = masks.mask
    rel_rms = np.sqrt(np.mean((result.prediction[fitted] - target[fitted]) ** 2) / np.mean(target[fitted] ** 2))
    print(f"{'converged' if result.success else 'NOT converged'} in {result.steps} steps ({result.seconds:.1f} s); "
          f"relative RMS residual {100 * rel_rms:.1f}%")
    print(result.table())

    # The environment map: the fitted sky (and its lit ground) on a larger equirectangular
    # camera, in the target's units (fitted exposure × white balance).
    args.out.mkdir(parents=True, exist_ok=True)
    result.to_json(args.out / "fitted.json")
    camera = scene.camera.resized(args.env_width, args.env_width // 2)
    env_scene = atmos.Scene(result.atmosphere, camera, scene.sun_direction, quadrature=quadrature)
    scale = result.exposure * np.asarray(result.white_balance, np.float64)
    env = scale * np.asarray(env_scene.render(), np.float64)
    atmos.write_image(args.out / "environment.exr", env, scene=env_scene)
    print(f"wrote {args.out / 'fitted.json'} and the {camera.width}×{camera.height} environment map "
          f"{args.out / 'environment.exr'} (load it in Blender as World → Environment Texture)")
    return result


if __name__ == "__main__":
    main()
