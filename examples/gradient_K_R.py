"""The image's derivative with respect to the Rayleigh constant K_R, as a picture.

``atmos.render`` is differentiable in every atmosphere field. One forward-mode pass
(``jax.jvp``) with a tangent atmosphere whose ``K_R`` leaf is 1 and every other leaf 0 gives
the radiance and dI/dK_R for every pixel at once. Writes ``<scene>_radiance.png``,
``<scene>_dI_dK_R.png`` (the derivative's luminance, or one ``--channel``, in a diverging
colour map: red where more K_R brightens the image, blue where it darkens it, white at 0,
scaled by its largest magnitude) and ``<scene>_dI_dK_R.exr`` (the raw RGB derivative).

    python examples/gradient_K_R.py --scene space --width 320 --height 180
"""

import argparse
from pathlib import Path

import equinox as eqx
import jax
import matplotlib
import numpy as np

import atmos

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--out", type=Path, default=Path("atmos-examples"), help="output folder")
    parser.add_argument("--scene", choices=("space", "ground", "sunset"), default="space")
    parser.add_argument("--channel", choices=("luminance", "R", "G", "B"), default="luminance")
    args = parser.parse_args(argv)

    scene = atmos.example_scene(args.scene, width=args.width, height=args.height)
    atmosphere = scene.atmosphere
    # The tangent: an Atmosphere pytree of zeros with K_R = 1 (tree_map skips validation).
    zeros = jax.tree_util.tree_map(np.zeros_like, atmosphere)
    tangent = eqx.tree_at(lambda a: a.K_R, zeros, np.ones_like(atmosphere.K_R))

    def image(atm):
        tile_size = min(args.width * args.height, 1 << 14)  # no padding beyond the image
        return atmos.render(atm, scene.camera, scene.sun_direction, tile_size=tile_size)

    radiance, dI_dK_R = jax.jvp(image, (atmosphere,), (tangent,))
    radiance, dI_dK_R = np.asarray(radiance), np.asarray(dI_dK_R)

    weights = {"luminance": [0.2126, 0.7152, 0.0722], "R": [1, 0, 0], "G": [0, 1, 0], "B": [0, 0, 1]}
    shown = dI_dK_R @ np.array(weights[args.channel], dtype=float)  # Rec. 709 luminance or one channel
    scale = float(np.abs(shown).max()) or 1.0

    args.out.mkdir(parents=True, exist_ok=True)
    written = [
        atmos.write_image(args.out / f"{args.scene}_radiance.png", radiance),
        atmos.write_image(args.out / f"{args.scene}_dI_dK_R.exr", dI_dK_R),
        args.out / f"{args.scene}_dI_dK_R.png",
    ]
    plt.imsave(written[-1], shown, cmap="RdBu_r", vmin=-scale, vmax=scale)
    for path in written:
        print(f"wrote {path}")
    K_R = float(atmosphere.K_R)
    print(f"K_R = {K_R:.4g}; colour scale ±{scale:.4g} per unit K_R "
          f"(a 1% change in K_R moves a pixel's {args.channel} by up to {0.01 * K_R * scale:.3g})")


if __name__ == "__main__":
    main()
