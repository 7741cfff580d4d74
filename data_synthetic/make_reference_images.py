"""Render reference sky images from the Preetham et al. (1999) model (``preetham.py``), not atmos.

These are fitting targets that the project did not render itself: an empirical daylight model,
written independently, evaluated on the rays of atmos cameras. Each image NAME comes as four
files in ``reference_images/``:

* ``NAME.exr``: linear RGB (float32) in :data:`preetham.ATMOS_RGB` (monochromatic primaries at
  680/550/440 nm, white E), in kcd/m² of luminance; 0 where masked. No atmos scene in the
  header: atmos did not render it.
* ``NAME.mask.png``: white where a pixel is sky (its ray points above the local horizon and,
  for the fisheye, lies inside the image circle), black elsewhere: ``atmos fit --mask``.
* ``NAME.scene.json``: the camera and sun in atmos's scene format, with the ``earth`` preset
  as the starting atmosphere and the gauss 16×8 quadrature, so that
  ``atmos fit NAME.exr --scene NAME.scene.json --mask NAME.mask.png --free K_R,K_M,g,H_M,exposure``
  runs as is.
* ``NAME.preetham.json``: the model parameters (turbidity, sun elevation and azimuth), the
  colour space, units and mask rule.

The set (12 images): the ``ground`` example camera of atmos (2 m above the surface, looking
19° up, 70° vertical fov; 96×64), towards and away from the sun, for turbidity 2, 3, 5 with
the sun at 30° and for the sun at 10°, 30°, 60° with turbidity 3; plus an all-sky 180° fisheye
(64×64, up = the zenith) and an equirectangular panorama (96×48, the lower half masked),
both of turbidity 3 with the sun at 30°, the same sky as two of the pinhole frames.

Run from anywhere: ``python data_synthetic/make_reference_images.py`` (about a second).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import preetham  # data_synthetic/preetham.py, beside this script

import atmos

HERE = Path(__file__).resolve().parent
OUT = HERE / "reference_images"
PINHOLE_SIZE = (96, 64)
FISHEYE_SIZE = (64, 64)
PANORAMA_SIZE = (96, 48)
#: (turbidity, sun elevation [deg]) of the pinhole frames, each towards and away from the sun.
PINHOLE_SKIES = ((2.0, 30.0), (3.0, 10.0), (3.0, 30.0), (3.0, 60.0), (5.0, 30.0))
#: The sky of the all-sky and panorama frames.
WIDE_SKY = (3.0, 30.0)


def sun_vector(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit sun direction in the ground camera's frame: z up, azimuth 0 along +y (where the
    ``ground`` camera looks), positive towards +x."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(e) * math.sin(a), math.cos(e) * math.cos(a), math.sin(e)])


def cameras() -> dict[str, atmos.Camera]:
    """The three camera kinds, all at the ``ground`` example's eye (2 m up, on the +z axis)."""
    ground = atmos.example_scene("ground", width=PINHOLE_SIZE[0], height=PINHOLE_SIZE[1]).camera
    eye = np.asarray(ground.position, float)
    fisheye = atmos.Camera(eye, eye + [0.0, 0.0, 1000.0], up=[0.0, 1.0, 0.0], fov_deg=180.0,
                           width=FISHEYE_SIZE[0], height=FISHEYE_SIZE[1], projection="fisheye")
    panorama = atmos.Camera(eye, eye + [0.0, 1000.0, 0.0], up=[0.0, 0.0, 1.0], fov_deg=360.0,
                            width=PANORAMA_SIZE[0], height=PANORAMA_SIZE[1], projection="equirectangular")
    return {"pinhole": ground, "fisheye": fisheye, "equirectangular": panorama}


def image_set() -> list[dict]:
    """Every image's name, camera, sun and model parameters."""
    cams = cameras()
    images = []
    for turbidity, elevation in PINHOLE_SKIES:
        for view, azimuth in (("toward", 0.0), ("away", 180.0)):
            images.append({"name": f"pinhole_T{turbidity:g}_sun{elevation:g}_{view}", "camera": cams["pinhole"],
                           "turbidity": turbidity, "sun_elevation_deg": elevation, "sun_azimuth_deg": azimuth,
                           "view": f"{view} the sun"})
    turbidity, elevation = WIDE_SKY
    images.append({"name": f"fisheye_T{turbidity:g}_sun{elevation:g}_allsky", "camera": cams["fisheye"],
                   "turbidity": turbidity, "sun_elevation_deg": elevation, "sun_azimuth_deg": 0.0,
                   "view": "all-sky, 180° equidistant fisheye looking up, image top towards azimuth 0"})
    images.append({"name": f"panorama_T{turbidity:g}_sun{elevation:g}", "camera": cams["equirectangular"],
                   "turbidity": turbidity, "sun_elevation_deg": elevation, "sun_azimuth_deg": 0.0,
                   "view": "equirectangular panorama, azimuth 0 at the centre column"})
    return images


def render(camera: atmos.Camera, sun: np.ndarray, turbidity: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) Preetham RGB on the camera's rays, 0 where masked, and the (H, W) sky mask."""
    _, directions = atmos.camera_rays(camera)
    directions = np.asarray(directions, np.float64)
    zenith = np.asarray(camera.position, np.float64)  # the local vertical at the eye
    sky = atmos.pixel_mask(camera) & preetham.above_horizon(directions, zenith)
    rgb = np.zeros(directions.shape)
    rgb[sky] = preetham.sky_rgb(directions[sky], sun, turbidity, zenith)
    return rgb, sky


def main() -> None:
    OUT.mkdir(exist_ok=True)
    earth = atmos.preset("earth")
    for item in image_set():
        name, camera = item["name"], item["camera"]
        sun = sun_vector(item["sun_elevation_deg"], item["sun_azimuth_deg"])
        rgb, sky = render(camera, sun, item["turbidity"])
        atmos.write_image(OUT / f"{name}.exr", rgb)
        atmos.write_image(OUT / f"{name}.mask.png", np.repeat(sky[..., None].astype(float), 3, axis=-1))
        scene = atmos.Scene(earth, camera, sun, view_steps=16, sun_steps=8, quadrature="gauss")
        scene.to_json(OUT / f"{name}.scene.json")
        info = {
            "model": "Preetham, Shirley & Smits 1999, 'A Practical Analytic Model for Daylight' (data_synthetic/preetham.py)",
            "turbidity": item["turbidity"],
            "sun_elevation_deg": item["sun_elevation_deg"],
            "sun_azimuth_deg": item["sun_azimuth_deg"],
            "azimuth_convention": "0 along +y (the pinhole camera's look direction), positive towards +x; z is the zenith",
            "view": item["view"],
            "projection": camera.projection,
            "rgb": "linear, monochromatic primaries at 680/550/440 nm (CIE 1931 2°), white E (preetham.ATMOS_RGB)",
            "units": "kcd/m² of luminance (the pixel is scale × RGB)",
            "scale": 1.0,
            "mask": "the ray points above the local horizon (elevation > 0) and, for a fisheye, is inside the image circle",
            "sky_pixels": int(sky.sum()),
        }
        (OUT / f"{name}.preetham.json").write_text(json.dumps(info, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
        print(f"{name:>32}: {int(sky.sum()):>5} sky pixels, RGB max {rgb.max(axis=(0, 1)).round(2)}, "
              f"mean {rgb[sky].mean(axis=0).round(2)}")


if __name__ == "__main__":
    main()
