"""The sky seen from the ground at mid-morning, written as linear EXR and sRGB PNG.

The camera stands 2 m above the surface of the ``earth`` preset and looks north and 19°
up with a 70° vertical field of view (the framing of ``atmos.example_scene("ground")``);
the sun is 44° high. Pass ``--sun`` to move it, e.g. ``--sun 0 1 0.02`` for a sunset.

    python examples/ground_view.py --width 640 --height 360 --out atmos-examples
"""

import argparse
import time
from pathlib import Path

import numpy as np

import atmos


def main(argv: list[str] | None = None) -> None:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--out", type=Path, default=Path("atmos-examples"), help="output folder")
    parser.add_argument("--sun", type=float, nargs=3, default=(0.4, 0.6, 0.7), help="direction towards the sun")
    parser.add_argument("--exposure", type=float, default=1.0, help="PNG exposure multiplier")
    args = parser.parse_args(argv)

    atmosphere = atmos.preset("earth")
    R_p = float(atmosphere.planet_radius)
    eye = R_p + 0.002  # km: 2 m above the ground
    camera = atmos.Camera(
        position=(0.0, 0.0, eye), look_at=(0.0, 60.0, eye + 21.0), up=(0.0, 0.0, 1.0),
        fov_deg=70.0, width=args.width, height=args.height,
    )
    sun = np.array(args.sun)

    start = time.perf_counter()
    radiance = np.asarray(atmos.render(atmosphere, camera, sun, view_steps=16, sun_steps=8))
    seconds = time.perf_counter() - start

    args.out.mkdir(parents=True, exist_ok=True)
    scene = atmos.Scene(atmosphere=atmosphere, camera=camera, sun_direction=sun)
    for name in ("ground_view.exr", "ground_view.png"):
        path = atmos.write_image(args.out / name, radiance, scene=scene, exposure=args.exposure)
        print(f"wrote {path}")
    r, g, b = radiance.reshape(-1, 3).mean(axis=0)
    print(f"{args.width}x{args.height} in {seconds:.2f} s (including compilation), "
          f"mean RGB ({r:.3f}, {g:.3f}, {b:.3f})")


if __name__ == "__main__":
    main()
