"""The scripts in examples/ run end to end at tiny sizes and write sensible images."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import atmos

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SIZE = ["--width", "48", "--height", "27"]

pytestmark = pytest.mark.slow


def run_example(name: str, *args: str, cwd: Path) -> str:
    """Run ``examples/<name>`` with this interpreter; return its stdout (fail on a non-zero exit)."""
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, f"{name} failed:\n{result.stdout}\n{result.stderr}"
    return result.stdout


def test_space_view_writes_exr_and_png_to_default_folder(tmp_path):
    """space_view.py writes a planet disc on black (bluish, with its scene in the EXR header) to ./atmos-examples."""
    stdout = run_example("space_view.py", *SIZE, cwd=tmp_path)
    out = tmp_path / "atmos-examples"
    assert f"wrote {Path('atmos-examples') / 'space_view.exr'}" in stdout
    radiance, scene = atmos.read_image(out / "space_view.exr")
    png, _ = atmos.read_image(out / "space_view.png")
    assert radiance.shape == png.shape == (27, 48, 3)
    assert np.all(np.isfinite(radiance)) and radiance.max() > 0.1
    assert np.all(radiance[:, 0] == 0) and np.all(radiance[:, -1] == 0)  # space beside the disc is black
    lit = radiance.max(axis=-1) > 0.05
    assert 0.05 < lit.mean() < 0.6
    assert radiance[lit, 2].mean() > radiance[lit, 0].mean()  # Rayleigh blue
    assert scene is not None and scene.camera.width == 48


def test_ground_view_sky_is_blue_above_a_dark_ground(tmp_path):
    """ground_view.py at noon gives a sky bluer than red above the horizon and a dark ground below it."""
    run_example("ground_view.py", *SIZE, "--sun", "0", "0", "1", "--out", str(tmp_path), cwd=tmp_path)
    radiance, _ = atmos.read_image(tmp_path / "ground_view.exr")
    png, _ = atmos.read_image(tmp_path / "ground_view.png")
    assert radiance.shape == png.shape == (27, 48, 3)
    assert np.all(np.isfinite(radiance))
    sky, ground = radiance[:8], radiance[-3:]
    assert sky[..., 2].mean() > 1.5 * sky[..., 0].mean() > 0
    assert ground.mean() < 0.1 * sky.mean()


def test_sun_sweep_frames_darken_towards_dusk_with_one_compilation(tmp_path):
    """sun_sweep.py writes frame_000…frame_002, compiles once, and its dusk frame is the darkest."""
    stdout = run_example("sun_sweep.py", *SIZE, "--frames", "3", "--out", str(tmp_path), cwd=tmp_path)
    assert "3 frames" in stdout and "1 compilation(s)" in stdout
    frames = sorted((tmp_path / "sun_sweep").glob("*.png"))
    assert [f.name for f in frames] == ["frame_000.png", "frame_001.png", "frame_002.png"]
    images = [atmos.read_image(f)[0] for f in frames]
    assert all(image.shape == (27, 48, 3) for image in images)
    noon, afternoon, dusk = (image.mean() for image in images)
    assert images[0][:8, :, 2].mean() > images[0][:8, :, 0].mean()  # blue noon sky
    assert dusk < 0.3 * min(noon, afternoon)
    assert dusk > 0  # still some twilight, not blank


def test_gradient_K_R_is_finite_nonzero_and_matches_finite_differences(tmp_path):
    """gradient_K_R.py writes a finite, non-zero dI/dK_R that agrees with a central finite difference."""
    stdout = run_example("gradient_K_R.py", *SIZE, "--out", str(tmp_path), cwd=tmp_path)
    assert re.search(r"colour scale ±[0-9.e+]+ per unit K_R", stdout)
    for name in ("space_radiance.png", "space_dI_dK_R.png", "space_dI_dK_R.exr"):
        assert (tmp_path / name).is_file()
    derivative, _ = atmos.read_image(tmp_path / "space_dI_dK_R.exr")
    picture, _ = atmos.read_image(tmp_path / "space_dI_dK_R.png")
    assert derivative.shape == (27, 48, 3) and picture.shape[:2] == (27, 48)
    assert np.all(np.isfinite(derivative)) and np.abs(derivative).max() > 0
    assert len(np.unique(picture.reshape(-1, picture.shape[-1]), axis=0)) > 10  # not a flat colour

    scene = atmos.example_scene("space", width=48, height=27)
    K_R = float(scene.atmosphere.K_R)
    h = 1e-2 * K_R
    up, down = (np.asarray(scene.replace(atmosphere=scene.atmosphere.replace(K_R=K_R + s)).render()) for s in (h, -h))
    finite_difference = (up - down) / (2 * h)
    assert np.abs(finite_difference - derivative).max() < 1e-2 * np.abs(derivative).max()


def test_fit_pipeline_recovers_truth_and_writes_report(tmp_path):
    """The end-to-end example fits a data_synthetic target from the earth preset, prints the
    truth beside the fit, and writes FITTED.json (loadable) and the report figure."""
    stdout = run_example("fit_pipeline.py", "--target", "sunset_ground", "--out", str(tmp_path / "fit"), cwd=tmp_path)
    assert "converged" in stdout and "NOT" not in stdout
    fitted = atmos.load_atmosphere(tmp_path / "fit" / "fitted.json")
    truth = atmos.load_atmosphere(EXAMPLES.parent / "data_synthetic" / "sunset_ground.truth.json")
    assert abs(float(fitted.H_M) / float(truth.H_M) - 1) < 1e-4
    assert (tmp_path / "fit" / "report" / "report.png").stat().st_size > 10_000
    assert "#version 300 es" in (tmp_path / "fit" / "fitted.frag").read_text()


def test_fit_photo_reads_exif_and_fits_the_demo_photo(tmp_path):
    """fit_photo.py makes a JPEG with EXIF time, GPS and focal length, takes the sun and the fov
    from it (NREL SPA via pvlib: Paris on a June afternoon has the sun ~40° up in the west),
    masks the clipped cloud and the ground, and writes a finite fit and its report."""
    stdout = run_example("fit_photo.py", "--width", "32", "--height", "24", "--max-steps", "3",
                         "--out", str(tmp_path / "photo"), cwd=tmp_path)
    match = re.search(r"sun: elevation ([0-9.]+)°, azimuth ([0-9.]+)°", stdout)
    assert match and 35 < float(match.group(1)) < 46 and 240 < float(match.group(2)) < 280
    assert re.search(r"vertical fov [0-9.]+°", stdout) and "saturated" in stdout
    fitted = atmos.load_atmosphere(tmp_path / "photo" / "fitted.json")
    assert np.isfinite(float(fitted.K_M)) and (tmp_path / "photo" / "report" / "report.png").is_file()


@pytest.mark.parametrize("name", ["fit_allsky.py", "fit_panorama.py"])
def test_fit_wide_angle_examples_run_on_the_reference_images(tmp_path, name):
    """The all-sky (fisheye) and panorama (equirectangular) examples mask what is not sky, fit
    the Preetham reference frame and write a finite result; the panorama one also writes an
    environment map (2:1, its equirectangular scene in the header, sky brighter than black)."""
    extra = ("--env-width", "32") if name == "fit_panorama.py" else ()
    stdout = run_example(name, "--max-steps", "2", "--quadrature", "midpoint", *extra,
                         "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert re.search(r"mask: \d+ of \d+ pixels fitted", stdout) and "relative RMS residual" in stdout
    fitted = atmos.load_atmosphere(tmp_path / "out" / "fitted.json")
    assert np.isfinite(float(fitted.H_M))
    if name == "fit_panorama.py":
        env, scene = atmos.read_image(tmp_path / "out" / "environment.exr")
        assert env.shape == (16, 32, 3) and scene.camera.projection == "equirectangular"
        assert np.all(np.isfinite(env)) and env[:8].mean() > 0
