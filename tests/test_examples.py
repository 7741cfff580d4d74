"""The scripts in examples/ run end to end, in this process (through each script's
``main(argv)``), and write sensible images; the real-image fits run to convergence and land
where a working fit lands."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest

import atmos

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SIZE = ["--width", "48", "--height", "27"]

pytestmark = pytest.mark.slow


@pytest.fixture
def run_example(tmp_path, capsys, monkeypatch):
    """``run_example(name, *args)``: ``examples/<name>``'s ``main(args)`` run in this process
    with ``tmp_path`` as the working folder; returns (its stdout, what main returned)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))  # fit_photo.py puts data_synthetic/ first

    def run(name: str, *args: str):
        spec = importlib.util.spec_from_file_location(f"example_{Path(name).stem}", EXAMPLES / name)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        capsys.readouterr()
        returned = module.main(list(args))
        return capsys.readouterr().out, returned

    return run


def relative_rms_residual(stdout: str) -> float:
    """The ``relative RMS residual N%`` a fit example prints, as a fraction."""
    match = re.search(r"relative RMS residual ([0-9.]+)%", stdout)
    assert match, stdout
    return float(match.group(1)) / 100


def test_space_view_writes_exr_and_png_to_default_folder(tmp_path, run_example):
    """space_view.py writes a planet disc on black (bluish, with its scene in the EXR header) to ./atmos-examples."""
    stdout = run_example("space_view.py", *SIZE)[0]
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


def test_ground_view_sky_is_blue_above_a_dark_ground(tmp_path, run_example):
    """ground_view.py at noon gives a sky bluer than red above the horizon and a dark ground below it."""
    run_example("ground_view.py", *SIZE, "--sun", "0", "0", "1", "--out", str(tmp_path))
    radiance, _ = atmos.read_image(tmp_path / "ground_view.exr")
    png, _ = atmos.read_image(tmp_path / "ground_view.png")
    assert radiance.shape == png.shape == (27, 48, 3)
    assert np.all(np.isfinite(radiance))
    sky, ground = radiance[:8], radiance[-3:]
    assert sky[..., 2].mean() > 1.5 * sky[..., 0].mean() > 0
    assert ground.mean() < 0.1 * sky.mean()


def test_sun_sweep_frames_darken_towards_dusk_with_one_compilation(tmp_path, run_example):
    """sun_sweep.py writes frame_000…frame_002, compiles once, and its dusk frame is the darkest."""
    stdout = run_example("sun_sweep.py", *SIZE, "--frames", "3", "--out", str(tmp_path))[0]
    assert "3 frames" in stdout and "1 compilation(s)" in stdout
    frames = sorted((tmp_path / "sun_sweep").glob("*.png"))
    assert [f.name for f in frames] == ["frame_000.png", "frame_001.png", "frame_002.png"]
    images = [atmos.read_image(f)[0] for f in frames]
    assert all(image.shape == (27, 48, 3) for image in images)
    noon, afternoon, dusk = (image.mean() for image in images)
    assert images[0][:8, :, 2].mean() > images[0][:8, :, 0].mean()  # blue noon sky
    assert dusk < 0.3 * min(noon, afternoon)
    assert dusk > 0  # still some twilight, not blank


def test_gradient_K_R_is_finite_nonzero_and_matches_finite_differences(tmp_path, run_example):
    """gradient_K_R.py writes a finite, non-zero dI/dK_R that agrees with a central finite difference."""
    stdout = run_example("gradient_K_R.py", *SIZE, "--out", str(tmp_path))[0]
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


def test_fit_pipeline_recovers_truth_and_writes_report(tmp_path, run_example):
    """The end-to-end example fits a data_synthetic target from the earth preset, prints the
    truth beside the fit, and writes FITTED.json (loadable) and the report figure."""
    stdout = run_example("fit_pipeline.py", "--target", "sunset_ground", "--out", str(tmp_path / "fit"))[0]
    assert "converged" in stdout and "NOT" not in stdout
    fitted = atmos.load_atmosphere(tmp_path / "fit" / "fitted.json")
    truth = atmos.load_atmosphere(EXAMPLES.parent / "data_synthetic" / "sunset_ground.truth.json")
    assert abs(float(fitted.H_M) / float(truth.H_M) - 1) < 1e-4
    assert (tmp_path / "fit" / "report" / "report.png").stat().st_size > 10_000
    assert "#version 300 es" in (tmp_path / "fit" / "fitted.frag").read_text()




# -- the real-image fits, run to convergence --------------------------------------------------
#
# Each fit starts from its scene's atmosphere (the earth preset: K_R 9.9e-5, g 0.76, H_M 1.2
# km) and fits a Preetham sky, which no atmos parameters reproduce exactly: the converged
# residual is the model mismatch, and the fitted values are far from the start. The ranges
# are about ±10% around what the fit converged to (float64, 2-core x86-64, December 2026),
# many times its own 1σ, and exclude the start: a fit that stopped early, diverged or fitted
# the wrong pixels misses them.

#: fit_allsky.py (64×64 fisheye, 3226 sky pixels): 53 steps, relative RMS residual 10.1%,
#: K_R 2.73e-4, K_M 1.05e-3, g 0.466, H_M 9.58 km, exposure 12.8.
ALLSKY_RESIDUAL = (0.08, 0.12)
ALLSKY_RANGES = {"K_R": (2.45e-4, 3.0e-4), "K_M": (0.9e-3, 1.2e-3), "g": (0.42, 0.51), "H_M": (8.5, 10.5)}
#: fit_panorama.py (96×48 equirectangular, 2302 sky pixels): 40 steps, residual 9.5%, K_R
#: 2.86e-4, K_M 1.18e-3, g 0.467, H_M 8.31 km, exposure 13.4.
PANORAMA_RESIDUAL = (0.075, 0.115)
PANORAMA_RANGES = {"K_R": (2.55e-4, 3.15e-4), "K_M": (1.0e-3, 1.35e-3), "g": (0.42, 0.51), "H_M": (7.3, 9.3)}
#: fit_photo.py's demo photo (96×64, 4005 pixels fitted, the building included; Cauchy loss,
#: priors H_M 1.2 ± 1.0 km and g 0.75 ± 0.15): 35 steps, residual 15.4%, K_R 3.84e-4, K_M
#: 3.8e-3, g 0.635, H_M 1.29 km (held near its prior: not asserted).
PHOTO_SIZE = ("96", "64")
PHOTO_RESIDUAL = (0.13, 0.18)
PHOTO_RANGES = {"K_R": (3.45e-4, 4.25e-4), "K_M": (3.0e-3, 4.7e-3), "g": (0.60, 0.67)}


def test_fit_photo_reads_exif_and_fits_the_demo_photo_to_convergence(tmp_path, run_example):
    """fit_photo.py makes a JPEG with EXIF time, GPS and focal length, takes the sun and the fov
    from it (NREL SPA via pvlib: Paris on a June afternoon has the sun ~40° up in the west),
    masks the clipped cloud and the ground, and fits the Preetham demo photo to convergence:
    a residual of a few percent (the planted building included) and the aerosol where a
    working fit puts it."""
    stdout, result = run_example("fit_photo.py", "--width", PHOTO_SIZE[0], "--height", PHOTO_SIZE[1],
                                 "--out", str(tmp_path / "photo"))
    match = re.search(r"sun: elevation ([0-9.]+)°, azimuth ([0-9.]+)°", stdout)
    assert match and 35 < float(match.group(1)) < 46 and 240 < float(match.group(2)) < 280
    assert re.search(r"vertical fov [0-9.]+°", stdout) and "saturated" in stdout
    assert result.success, result.message
    assert PHOTO_RESIDUAL[0] < relative_rms_residual(stdout) < PHOTO_RESIDUAL[1]
    for key, (low, high) in PHOTO_RANGES.items():
        assert low < float(getattr(result.atmosphere, key)) < high, key
    fitted = atmos.load_atmosphere(tmp_path / "photo" / "fitted.json")
    assert float(fitted.K_M) == float(result.atmosphere.K_M)
    assert (tmp_path / "photo" / "report" / "report.png").is_file()


def test_fit_allsky_converges_on_the_fisheye_reference_image(tmp_path, run_example):
    """fit_allsky.py masks what is not sky in the 180° fisheye Preetham frame (outside the image
    circle, the sun) and fits it to convergence, with a residual and parameters where a
    working fit lands."""
    stdout, result = run_example("fit_allsky.py", "--out", str(tmp_path / "out"))
    assert re.search(r"mask: \d+ of \d+ pixels fitted", stdout)
    assert result.success, result.message
    assert ALLSKY_RESIDUAL[0] < relative_rms_residual(stdout) < ALLSKY_RESIDUAL[1]
    for key, (low, high) in ALLSKY_RANGES.items():
        assert low < float(getattr(result.atmosphere, key)) < high, key
    assert float(atmos.load_atmosphere(tmp_path / "out" / "fitted.json").H_M) == float(result.atmosphere.H_M)


def test_fit_panorama_converges_and_writes_an_environment_map(tmp_path, run_example):
    """fit_panorama.py fits the equirectangular Preetham frame to convergence (residual and
    parameters where a working fit lands) and writes the fitted sky as an environment map
    (2:1, its equirectangular scene in the header, sky brighter than black)."""
    stdout, result = run_example("fit_panorama.py", "--env-width", "32", "--out", str(tmp_path / "out"))
    assert re.search(r"mask: \d+ of \d+ pixels fitted", stdout)
    assert result.success, result.message
    assert PANORAMA_RESIDUAL[0] < relative_rms_residual(stdout) < PANORAMA_RESIDUAL[1]
    for key, (low, high) in PANORAMA_RANGES.items():
        assert low < float(getattr(result.atmosphere, key)) < high, key
    env, scene = atmos.read_image(tmp_path / "out" / "environment.exr")
    assert env.shape == (16, 32, 3) and scene.camera.projection == "equirectangular"
    assert np.all(np.isfinite(env)) and env[:8].mean() > 0


def test_fit_sky_scan_converges_on_the_morning_scan_with_a_physical_aerosol(tmp_path, run_example):
    """fit_sky_scan.py fits the 07:50 Kider scan (multiple scattering, α free) to convergence with a residual
    and an aerosol near where benchmarks/fit_measured.py measured it at 7 bands (7.5% relative RMS, α 2.4, g
    0.64, H_M 1.3 km, τ550 0.06): fails if reading, the absolute sun or the spectral fit breaks. At 3 of the
    example's 7 bands (440, 560, 680 nm), a third of the 7-band fit's time (92 s against 283-317 s in CI): 40
    steps, 7.7% RMS, α 2.22, g 0.635, H_M 3.4 km, τ550 0.044. The exposure's bound is loose (0.5-1.5; the fit
    gives 0.82, 0.70 at 7 bands; issue 22's goal is within 10% of 1, not met yet)."""
    stdout, result = run_example("fit_sky_scan.py", "--wavelengths", "0.44,0.56,0.68", "--out", str(tmp_path / "out"))
    assert result.success, result.message
    assert relative_rms_residual(stdout) < 0.09
    atm = result.atmosphere
    assert 0.3 <= float(atm.angstrom_exponent) <= 2.5 and 0.5 <= float(atm.g) <= 0.9 and 0.3 <= float(atm.H_M) <= 6.0
    assert 0.5 < float(result.exposure) < 1.5
    assert (tmp_path / "out" / "fitted.json").is_file() and (tmp_path / "out" / "report" / "report.png").is_file()
