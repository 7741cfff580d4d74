"""The ``earth`` preset seen from space, written as linear EXR and sRGB PNG.

The camera is 21 896 km from the planet's centre, looking at it with a 45° vertical field
of view (the framing of ``atmos.example_scene("space")``); the sun comes from (1, 0.3, 0.5).
The EXR carries the scene in its header, so ``atmos render`` can re-render it.

    python examples/space_view.py --width 640 --height 360 --out atmos-examples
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
    parser.add_argument("--exposure", type=float, default=1.0, help="PNG exposure multiplier")
    args = parser.parse_args(argv)

    atmosphere = atmos.preset("earth")
    camera = atmos.Camera(
        position=(0.0, 0.0, 21896.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
        fov_deg=45.0, width=args.width, height=args.height,
    )
    sun = np.array([1.0, 0.3, 0.5])

    start = time.perf_counter()
    radiance = atmos.render(atmosphere, camera, sun, view_steps=16, sun_steps=8)
    radiance = np.asarray(radiance)
    seconds = time.perf_counter() - start

    args.out.mkdir(parents=True, exist_ok=True)
    scene = atmos.Scene(atmosphere=atmosphere, camera=camera, sun_direction=sun)
    for name in ("space_view.exr", "space_view.png"):
        path = atmos.write_image(args.out / name, radiance, scene=scene, exposure=args.exposure)
        print(f"wrote {path}")
    print(f"{args.width}x{args.height} in {seconds:.2f} s (including compilation), "
          f"max radiance {radiance.max():.3g}")


if __name__ == "__main__":
    main()
