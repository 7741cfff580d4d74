"""What the viewer's tests share (``tests/test_viewer.py``, the page; ``tests/test_viewer_server.py``,
its server): a fit result whose values need every digit of a double, and a server of it (the
module-scoped fixtures ``fit_file`` and ``server`` of ``tests/conftest.py``)."""

from __future__ import annotations

import json
from pathlib import Path

from atmos._app._viewer import ViewerServer, view_data

DATA = Path(__file__).resolve().parent.parent / "data_synthetic"

# A fit result whose values need every digit of a double.
FIT_ATMOSPHERE = {
    **json.loads((DATA / "terminator_dusk.truth.json").read_text(encoding="utf-8")),
    "g": 0.7123456789012345,
    "H_M": 1.0000000000000002,
    "sun_intensity": [19.999999999999996, 20.25, 21.125],
    # The absorption and ground rows (the file predates them): values that float32 would round.
    "K_MA": 2.5000000000000001e-05,
    "K_O": [6.5e-05, 0.00018810000000000001, 8.5e-06],
    "ozone_height": 25.000000000000004,
    "ozone_half_width": 15.0,
    "surface_albedo": [0.1, 0.2, 0.30000000000000004],
    # The aerosol's rows (the file predates them too): an Ångström exponent and a second lobe.
    "angstrom_exponent": 1.3000000000000003,
    "g2": -0.45000000000000007,
    "g2_weight": 0.20000000000000004,
}


def write_fit_file(folder: Path) -> Path:
    """``folder/fit.json``: a fit result holding :data:`FIT_ATMOSPHERE` (each test module's
    ``fit_file`` fixture)."""
    path = folder / "fit.json"
    path.write_text(json.dumps({"atmosphere": FIT_ATMOSPHERE, "fit": {"success": True, "loss": 1e-9}}), encoding="utf-8")
    return path


def serving(fit_file: Path):
    """A started :class:`ViewerServer` of ``fit_file`` (a context manager; the ``server`` fixtures)."""
    return ViewerServer(view_data(fit_file)).start()
