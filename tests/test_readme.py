"""The README's Python example runs as written (at a smaller image size)."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs():
    """The first ```python block of the README executes and gives a finite sky and derivative."""
    code = re.search(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    code = code.replace("width=640, height=360", "width=32, height=18")
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    sky, derivative = np.asarray(namespace["sky"]), np.asarray(namespace["dsky_dKR"])
    assert sky.shape == (18, 32, 3) and np.all(np.isfinite(sky)) and sky.max() > 0
    assert np.all(np.isfinite(derivative)) and np.abs(derivative).max() > 0


def test_readme_fitting_example_runs(tmp_path, monkeypatch):
    """The README's fitting example converges and writes a FITTED.json that loads back."""
    import atmos

    code = next(c for c in re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
                if "fitted.json" in c)
    (tmp_path / "data_synthetic").symlink_to(README.parent / "data_synthetic")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    assert namespace["result"].success
    truth = atmos.load_atmosphere(README.parent / "data_synthetic" / "earth_limb_noon.truth.json")
    fitted = atmos.load_atmosphere(tmp_path / "fitted.json")
    assert abs(float(fitted.K_R) / float(truth.K_R) - 1) < 1e-4


def test_readme_spectral_example_runs():
    """The README's spectral example renders 7 bands of absolute radiance and converts them to linear sRGB."""
    import atmos

    code = next(c for c in re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
                if "spectrum_to_rgb" in c)
    namespace: dict = {"atmos": atmos, "sun": [0.0, 1.0, 0.5],
                       "camera": atmos.Camera(position=(0, 0, 6360.5), look_at=(1, 0, 6360.6), width=8, height=6)}
    exec(compile(code, str(README), "exec"), namespace)
    radiance, rgb = np.asarray(namespace["radiance"]), np.asarray(namespace["rgb"])
    assert radiance.shape == (6, 8, 7) and rgb.shape == (6, 8, 3)
    # Absolute: a clear day sky at 440-680 nm is of the order of 0.01-0.5 W m⁻² sr⁻¹ nm⁻¹.
    assert 0.005 < float(np.median(radiance)) < 1.0 and np.all(rgb > 0)


def test_readme_limits_table_is_what_atmos_limits_prints(capsys):
    """The README's resource policy (between the limits-table markers) is `atmos limits`'s
    output, so every limit it states is the constant that enforces it."""
    from atmos._app._cli import main

    assert main(["limits"]) == 0
    printed = capsys.readouterr().out
    text = README.read_text(encoding="utf-8")
    table = text.split("<!-- limits-table:start -->", 1)[1].split("<!-- limits-table:end -->", 1)[0]
    assert table.strip() == printed.strip()
    assert printed.count("\n") >= 12
