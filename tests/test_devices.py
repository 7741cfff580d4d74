"""The render dealt over two CPU devices equals the one-device render.

The rest of the suite runs on one CPU device (``ATMOS_CPU_DEVICES=1``, set in
tests/conftest.py, so that no program is compiled once per device); this module is the one
place that starts JAX with two, in a subprocess (JAX fixes its device count when its backend
starts).
"""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np

import atmos

#: Rays per tile: smaller than half the image's rays, so that both device counts use this
#: tile size (one compiled program) and the two-device render has tiles on both devices.
TILE = 256
WIDTH, HEIGHT = 48, 27

#: ``python -c`` code: the ground view rendered on however many devices ATMOS_CPU_DEVICES
#: asks for, saved (radiance, transmittance, device count) to the .npz named by argv[1].
RENDER = f"""
import sys
import jax
import numpy as np
import atmos
scene = atmos.example_scene("ground", width={WIDTH}, height={HEIGHT})
radiance, transmittance = scene.render(return_transmittance=True, tile_size={TILE})
np.savez(sys.argv[1], radiance=np.asarray(radiance), transmittance=np.asarray(transmittance),
         devices=len(jax.devices()))
"""


def test_two_cpu_devices_render_the_same_image_as_one(tmp_path):
    """ATMOS_CPU_DEVICES=2: two CPU devices, the tiles dealt between them, and a radiance and
    transmittance identical, bit for bit, to this process's one-device render."""
    assert len(jax.devices()) == 1  # conftest's ATMOS_CPU_DEVICES=1
    out = tmp_path / "two_devices.npz"
    result = subprocess.run([sys.executable, "-c", RENDER, str(out)], env={**os.environ, "ATMOS_CPU_DEVICES": "2"},
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    two = np.load(out)
    assert int(two["devices"]) == 2
    assert WIDTH * HEIGHT > 2 * TILE  # more than one tile per device

    scene = atmos.example_scene("ground", width=WIDTH, height=HEIGHT)
    radiance, transmittance = (np.asarray(x) for x in scene.render(return_transmittance=True, tile_size=TILE))
    assert radiance.shape == (HEIGHT, WIDTH, 3) and radiance.max() > 0
    np.testing.assert_array_equal(two["radiance"], radiance)
    np.testing.assert_array_equal(two["transmittance"], transmittance)
