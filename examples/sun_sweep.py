"""The sky from the ground as the sun sinks from noon to dusk: a numbered PNG sequence.

The sun's elevation falls linearly from 90° (overhead) to ``--end`` degrees (default −4°,
just below the horizon) in the direction the camera looks (the ``ground_view.py`` framing),
one frame per step: ``frame_000.png``, ``frame_001.png``, … at one fixed exposure.

The sun direction is an ordinary (traced) argument of one ``jax.jit``-compiled render, so
all frames share a single compilation; the script counts traces and checks that. Make a
video with e.g. ``ffmpeg -i atmos-examples/sun_sweep/frame_%03d.png sweep.mp4``.

    python examples/sun_sweep.py --frames 24 --width 320 --height 180
"""

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import atmos


def main(argv: list[str] | None = None) -> None:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--out", type=Path, default=Path("atmos-examples"), help="output folder")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--end", type=float, default=-4.0, help="final sun elevation [degrees]")
    parser.add_argument("--exposure", type=float, default=1.0, help="PNG exposure multiplier")
    args = parser.parse_args(argv)

    atmosphere = atmos.preset("earth")
    eye = float(atmosphere.planet_radius) + 0.002  # km: 2 m above the ground
    camera = atmos.Camera(
        position=(0.0, 0.0, eye), look_at=(0.0, 60.0, eye + 21.0), up=(0.0, 0.0, 1.0),
        fov_deg=70.0, width=args.width, height=args.height,
    )

    traces = 0

    @jax.jit
    def render_frame(sun):
        nonlocal traces
        traces += 1  # runs only while tracing, i.e. once per compilation
        tile_size = min(args.width * args.height, 1 << 14)  # no padding beyond the image
        return atmos.render(atmosphere, camera, sun, view_steps=16, sun_steps=8, tile_size=tile_size)

    folder = args.out / "sun_sweep"
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    for i, elevation in enumerate(np.linspace(90.0, args.end, args.frames)):
        e = np.radians(elevation)
        sun = np.array([0.0, np.cos(e), np.sin(e)])  # towards +y, where the camera looks
        radiance = np.asarray(render_frame(sun))
        path = atmos.write_image(folder / f"frame_{i:03d}.png", radiance, exposure=args.exposure)
        print(f"wrote {path}  sun elevation {elevation:6.2f}°  mean radiance {radiance.mean():.4f}")

    seconds = time.perf_counter() - start
    print(f"{args.frames} frames in {seconds:.2f} s, {traces} compilation(s)")
    if traces != 1:
        raise SystemExit(f"expected one compilation for all frames, got {traces}")


if __name__ == "__main__":
    main()
