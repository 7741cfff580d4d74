"""Fit a photograph: an 8-bit sRGB JPEG whose EXIF gives the time, the place and the lens.

The photo's header gives what a pinhole render needs besides the camera's pointing: the
sun's direction comes from the EXIF time and GPS position (NREL SPA through pvlib,
``atmos.photo_metadata`` → ``atmos.apply_photo_metadata``), the field of view from the 35 mm
equivalent focal length. The scene file gives the rest (where the camera stands and looks).
The fit then handles what a photograph brings:

- unknown exposure and white balance: the ``exposure`` and ``white_balance`` nuisances
  (started at the closed-form best scale of the first render);
- clipped highlights, the sun and the ground: ``fitting.auto_mask`` (8-bit: clip level 1.0);
- a building, a cloud: the Cauchy loss, so pixels the sky model cannot explain lose their pull;
- a single view's K_M–H_M degeneracy: weak priors on H_M and g.

Without ``--photo`` it first makes a demo photo of its own: a Preetham sky
(``data_synthetic/preetham.py``, not atmos's model) over Paris on a June afternoon, with a
dark building and a clipped cloud planted in it, saved as a JPEG with EXIF time, GPS and focal
length, which is then fitted as any photo would be.

    python examples/fit_photo.py [--photo PHOTO.jpg --scene SCENE.json] [--out atmos-examples/photo]
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

import atmos
import fitting
from atmos.internal import encode_srgb
from fitting._report import write_report

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "data_synthetic"))

#: Where and when the demo photo is "taken": Paris, 21 June 2024, 17:30 CEST.
DEMO_TIME, DEMO_LATITUDE, DEMO_LONGITUDE = "2024-06-21T17:30:00+02:00", 48.8566, 2.3522
#: The demo camera: 2 m above the ground, looking west-south-west (azimuth 250°), 8° up.
DEMO_AZIMUTH_DEG, DEMO_PITCH_DEG, DEMO_FOCAL_35MM = 250.0, 8.0, 28


def demo_scene(width: int, height: int) -> dict:
    """A scene dict without sun and fov: the photo's EXIF will give them."""
    eye = atmos.preset("earth").planet_radius + 0.002
    a, p = np.radians(DEMO_AZIMUTH_DEG), np.radians(DEMO_PITCH_DEG)
    # x east, y north, z up at the eye (atmos.sun_direction_at's frame for a camera on +z).
    forward = [np.cos(p) * np.sin(a), np.cos(p) * np.cos(a), np.sin(p)]
    return {"atmosphere": "earth",
            "camera": {"position": [0.0, 0.0, eye], "look_at": [1000 * forward[0], 1000 * forward[1], eye + 1000 * forward[2]],
                       "up": [0.0, 0.0, 1.0], "width": width, "height": height},
            "quadrature": "gauss"}


def make_demo_photo(path: Path, scene: dict) -> None:
    """Write a JPEG of a Preetham sky (turbidity 3) with a building and a cloud, and EXIF."""
    import preetham

    fov = np.degrees(2 * np.arctan(np.hypot(24, 36) * scene["camera"]["height"]
                                   / np.hypot(scene["camera"]["width"], scene["camera"]["height"]) / (2 * DEMO_FOCAL_35MM)))
    camera = atmos.Camera(**{**scene["camera"], "fov_deg": float(fov)})
    sun = atmos.sun_direction_at(DEMO_TIME, DEMO_LATITUDE, DEMO_LONGITUDE, position=camera.position)
    _, directions = (np.asarray(a, np.float64) for a in atmos.camera_rays(camera))
    zenith = np.asarray(camera.position, np.float64)
    sky = preetham.above_horizon(directions, zenith)
    rgb = np.zeros(directions.shape)
    rgb[sky] = preetham.sky_rgb(directions[sky], sun, 3.0, zenith)
    rgb = 0.6 * rgb / np.percentile(rgb[sky], 90)  # the camera's exposure: the sky's 90th percentile at 0.6
    rgb[~sky] = 0.05  # dark ground
    h, w = rgb.shape[:2]
    rgb[int(0.45 * h):, int(0.08 * w):int(0.22 * w)] = [0.08, 0.07, 0.06]  # a building on the horizon
    yy, xx = np.mgrid[:h, :w]
    cloud = ((xx - 0.7 * w) / (0.09 * w)) ** 2 + ((yy - 0.25 * h) / (0.07 * h)) ** 2 < 1
    rgb[cloud] = 1.3  # a bright cloud, clipped by the sensor
    encoded = encode_srgb(rgb)  # clip at 1 (the sensor), sRGB, 8 bits
    spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
    spec.attribute("Exif:DateTimeOriginal", "2024:06:21 17:30:00")
    spec.attribute("Exif:OffsetTimeOriginal", "+02:00")
    spec.attribute("GPS:Latitude", "float[3]", (48.0, 51.0, 23.76))  # degrees, minutes, seconds
    spec.attribute("GPS:LatitudeRef", "N")
    spec.attribute("GPS:Longitude", "float[3]", (2.0, 21.0, 7.92))
    spec.attribute("GPS:LongitudeRef", "E")
    spec.attribute("Exif:FocalLengthIn35mmFilm", DEMO_FOCAL_35MM)
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise SystemExit(f"could not write {path}: {oiio.geterror()}")
    out.write_image(encoded)
    out.close()


def main(argv: list[str] | None = None) -> fitting.FitResult:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None); return the fit."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photo", type=Path, help="an sRGB photo with EXIF time, GPS and focal length")
    parser.add_argument("--scene", type=Path, help="scene JSON: camera position and pointing (sun and fov from EXIF)")
    parser.add_argument("--out", type=Path, default=Path("atmos-examples/photo"), help="output folder")
    parser.add_argument("--width", type=int, default=96, help="demo photo width [px]")
    parser.add_argument("--height", type=int, default=64, help="demo photo height [px]")
    parser.add_argument("--max-steps", type=int, default=100, help="solver iteration limit")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    if args.photo is None:
        scene_dict = demo_scene(args.width, args.height)
        args.photo = args.out / "demo_photo.jpg"
        make_demo_photo(args.photo, scene_dict)
        print(f"wrote the demo photo {args.photo} (a Preetham sky, not atmos's model)")
    else:
        if args.scene is None:
            parser.error("--photo needs --scene (where the camera stands and looks)")
        scene_dict = json.loads(args.scene.read_text(encoding="utf-8"))

    info = atmos.photo_metadata(args.photo)
    for note in info.notes:
        print(f"note: {note}")
    print(f"EXIF: {info.time}, {info.latitude:.4f}°, {info.longitude:.4f}°, 35 mm equivalent "
          f"{info.focal_length_35mm} mm → vertical fov {info.fov_deg:.1f}°")
    scene = atmos.Scene.from_dict(atmos.apply_photo_metadata(scene_dict, info))
    zenith, azimuth = atmos.solar_position(info.time, info.latitude, info.longitude)
    print(f"sun: elevation {90 - zenith:.1f}°, azimuth {azimuth:.1f}° (NREL SPA via pvlib)")

    target, _ = atmos.read_image(args.photo)  # 8-bit sRGB, decoded to linear
    target = target[..., :3]
    masks = fitting.auto_mask(target, scene.camera, scene.sun_direction, scene.atmosphere, clip_level=1.0)
    print(masks.summary())
    result = fitting.fit(
        target, scene.camera, scene.sun_direction, scene.atmosphere,
        free=("K_R", "K_M", "g", "H_M", "exposure", "white_balance"),
        mask=masks.mask, loss="cauchy", priors={"H_M": (1.2, 1.0), "g": (0.75, 0.15)},
        quadrature=scene.quadrature, max_steps=args.max_steps,
        # A model that cannot match the image exactly leaves residuals, and Gauss–Newton then
        # converges only linearly in the tail: 1e-6 stops there instead of crawling on.
        rtol=1e-6, atol=1e-6,
    )
    fitted = masks.mask
    rel_rms = np.sqrt(np.mean((result.prediction[fitted] - target[fitted]) ** 2) / np.mean(target[fitted] ** 2))
    print(f"{'converged' if result.success else 'NOT converged'} in {result.steps} steps ({result.seconds:.1f} s): "
          f"{result.message}; relative RMS residual {100 * rel_rms:.1f}% over the fitted pixels (the building included)")
    print(result.table())
    result.to_json(args.out / "fitted.json")
    write_report(args.out / "report", result, scene, target, mask=masks)
    print(f"wrote {args.out / 'fitted.json'} and {args.out / 'report' / 'report.png'}")
    return result


if __name__ == "__main__":
    main()
