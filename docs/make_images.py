"""Render the README's pictures: the three example scenes of the earth preset, side by side.

Run from the repository root: ``python docs/make_images.py`` (about a minute on 2 cores).
"""

from pathlib import Path

import numpy as np

import atmos

WIDTH, HEIGHT = 480, 270


def main() -> None:
    out = Path(__file__).parent
    panels = []
    for name in ("space", "ground", "sunset"):
        scene = atmos.example_scene(name, width=WIDTH, height=HEIGHT)
        panels.append(np.asarray(scene.render()))
    gap = np.zeros((HEIGHT, 4, 3), np.float32)
    strip = np.concatenate([panels[0], gap, panels[1], gap, panels[2]], axis=1)
    atmos.write_image(out / "examples.png", strip)
    print(f"wrote {out / 'examples.png'}")


if __name__ == "__main__":
    main()
