"""Scenes: an atmosphere, a camera, a sun and step counts, as one JSON document.

A scene file looks like::

    {"atmosphere": "earth" | {"K_R": ..., ...} | {"preset": "earth", "g": 0.8},
     "camera": {"position": [...], "look_at": [...], "up": [...], "fov_deg": 45,
                "width": 640, "height": 480},
     "sun_direction": [1, 0.3, 0.5], "view_steps": 16, "sun_steps": 8, "quadrature": "midpoint",
     "scattering": "single"}

``view_steps``, ``sun_steps``, ``quadrature`` and ``scattering`` are optional (16, 8, ``"midpoint"`` and
``"single"``). Unknown keys are errors. An EXR
written by ``atmos render`` carries its scene in its header and can stand in for the file.

Instead of ``sun_direction`` (exactly one of the two), the sun may be given by a time and a
place on Earth::

    "sun": {"time": "2024-06-21T19:30:00+02:00", "latitude": 48.85, "longitude": 2.35,
            "altitude": 35}

``time`` is ISO-8601 with a UTC offset or ``Z``; ``latitude`` [°] in [−90, 90] (north
positive), ``longitude`` [°] in [−180, 180] (east positive); ``altitude`` [m] above sea level
is optional (0), as is ``north``, a direction whose horizontal part is north at the camera
(default the scene's +y axis; needed when the camera is on the y axis). The direction is
then NREL's solar position (:func:`atmos.solar_position`) turned into the camera's local
frame: up is ``camera.position``'s direction, north the horizontal part of +y, east
north × up; for a camera on the +z axis x is east, y north, z up. A sun below the horizon is
allowed (twilight). The scene keeps the ``sun`` object (it is what :meth:`Scene.to_dict`
writes, and what an EXR header carries) and derives ``sun_direction`` from it.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from ._atmosphere import Atmosphere
from ._camera import Camera
from ._errors import SceneError
from ._files import dumps_json, read_json, write_text_atomic
from ._render import check_outside_planet, check_quadrature, check_scattering, check_steps, check_sun_direction, render
from ._sun import SunSpec

__all__ = ["Scene", "load_scene", "SCENE_FORMAT_VERSION"]

SCENE_FORMAT_VERSION = 1
_SCENE_KEYS = ("atmosphere", "camera", "sun_direction", "sun", "view_steps", "sun_steps", "quadrature", "scattering",
               "version", "atmos_version")
_REQUIRED_AND_RENDER_KEYS = 8  # _SCENE_KEYS[:8] are what a user writes


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything needed to render an image.

    Give ``sun_direction`` or ``sun`` (a :class:`atmos.SunSpec`, or its dict: a time and a
    place), not both; with ``sun``, ``sun_direction`` is derived from it at the camera's
    position (and derived again by :meth:`replace`).

    Examples
    --------
    >>> import atmos
    >>> scene = atmos.Scene.from_dict({"atmosphere": "earth",
    ...     "camera": {"position": [0, 0, 20000], "look_at": [0, 0, 0], "up": [0, 1, 0],
    ...                "fov_deg": 40, "width": 8, "height": 8},
    ...     "sun_direction": [1, 0, 0]})
    >>> scene.render().shape
    (8, 8, 3)
    """

    atmosphere: Atmosphere
    camera: Camera
    sun_direction: np.ndarray | None = None
    view_steps: int = 16
    sun_steps: int = 8
    quadrature: str = "midpoint"
    scattering: str = "single"
    sun: SunSpec | None = None

    def __post_init__(self):
        if self.sun is not None:
            if self.sun_direction is not None:
                raise SceneError("sun", "give either sun or sun_direction, not both")
            sun = self.sun if isinstance(self.sun, SunSpec) else SunSpec.from_dict(self.sun)
            object.__setattr__(self, "sun", sun)
            object.__setattr__(self, "sun_direction", sun.direction(self.camera.position))
        elif self.sun_direction is None:
            raise SceneError("sun_direction", "is required (or sun: a time and a place)")
        object.__setattr__(self, "sun_direction", check_sun_direction(self.sun_direction))
        check_quadrature(self.quadrature)
        check_scattering(self.scattering)
        view_steps, sun_steps = check_steps(self.view_steps, self.sun_steps, self.quadrature)
        object.__setattr__(self, "view_steps", view_steps)  # plain ints (NumPy ones are not JSON)
        object.__setattr__(self, "sun_steps", sun_steps)
        check_outside_planet(self.atmosphere, self.camera.position[None])

    def render(self, **kwargs):
        """:func:`atmos.render` of this scene (keyword arguments are passed on)."""
        kwargs = {"view_steps": self.view_steps, "sun_steps": self.sun_steps, "quadrature": self.quadrature,
                  "scattering": self.scattering, **kwargs}
        return render(self.atmosphere, self.camera, self.sun_direction, **kwargs)

    def replace(self, **changes) -> Scene:
        """A copy with some fields changed (validated again).

        A new ``sun_direction`` replaces a ``sun`` spec; a scene with a ``sun`` spec derives its
        direction again (for a new camera position, say).
        """
        if "sun_direction" in changes and "sun" not in changes:
            changes["sun"] = None
        elif changes.get("sun", self.sun) is not None and "sun_direction" not in changes:
            changes["sun_direction"] = None
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values, including the format and package versions."""
        from ._version import __version__

        sun = ({"sun": self.sun.to_dict()} if self.sun is not None
               else {"sun_direction": [float(v) for v in self.sun_direction]})
        return {
            "atmosphere": self.atmosphere.to_dict(),
            "camera": self.camera.to_dict(),
            **sun,
            "view_steps": self.view_steps,
            "sun_steps": self.sun_steps,
            "quadrature": self.quadrature,
            "scattering": self.scattering,
            "version": SCENE_FORMAT_VERSION,
            "atmos_version": __version__,
        }

    def to_json(self, path: str | os.PathLike | None = None, *, field: str = "output") -> str:
        """Serialise; also write atomically to ``path`` if given (``field`` names it in errors)."""
        text = dumps_json(self.to_dict())
        if path is not None:
            write_text_atomic(path, text, field)
        return text

    @classmethod
    def from_dict(cls, data: Any) -> Scene:
        """From parsed JSON (see the module docstring)."""
        if not isinstance(data, dict):
            raise SceneError("scene", "must be a JSON object")
        unknown = sorted(set(data) - set(_SCENE_KEYS))
        if unknown:
            raise SceneError(unknown[0], f"is not a scene field (known: {', '.join(_SCENE_KEYS[:_REQUIRED_AND_RENDER_KEYS])})")
        for key in ("atmosphere", "camera"):
            if key not in data:
                raise SceneError(key, "is required")
        if "sun" in data and "sun_direction" in data:
            raise SceneError("sun", "give either sun or sun_direction, not both")
        if "sun" not in data and "sun_direction" not in data:
            raise SceneError("sun_direction", "is required (or sun: a time and a place)")
        version = data.get("version", SCENE_FORMAT_VERSION)
        if version != SCENE_FORMAT_VERSION:
            raise SceneError("version", f"must be {SCENE_FORMAT_VERSION}, got {version!r}")
        return cls(
            atmosphere=Atmosphere.from_dict(data["atmosphere"]),
            camera=Camera.from_dict(data["camera"]),
            # Checked here: a null sun_direction is an error, not "absent" (after the
            # atmosphere and camera, so errors come in the file's order).
            sun_direction=None if "sun" in data else check_sun_direction(data["sun_direction"]),
            view_steps=data.get("view_steps", 16),
            sun_steps=data.get("sun_steps", 8),
            quadrature=data.get("quadrature", "midpoint"),
            scattering=data.get("scattering", "single"),
            sun=SunSpec.from_dict(data["sun"]) if "sun" in data else None,
        )


def load_scene(path: str | os.PathLike) -> Scene:
    """Load a scene from a JSON file, or from the header of an EXR written by atmos.

    Parameters
    ----------
    path
        A scene file (``.json``: the format of :meth:`Scene.to_json`, see the module
        docstring) or an ``.exr`` that :func:`atmos.write_image` wrote with its scene.

    Returns
    -------
    Scene
        The scene, validated like the constructor.

    Raises
    ------
    SceneError
        The EXR carries no atmos scene, or a field of the file is missing or invalid (the
        message names the field).

    Examples
    --------
    >>> import atmos, os, tempfile
    >>> scene = atmos.example_scene("ground", width=8, height=8)
    >>> path = os.path.join(tempfile.mkdtemp(), "ground.json")
    >>> _ = scene.to_json(path)
    >>> loaded = atmos.load_scene(path)
    >>> loaded.camera.width, float(loaded.atmosphere.H_R)
    (8, 8.0)
    """
    path = Path(path)
    if path.suffix.lower() == ".exr":
        from ._image_file import open_image, scene_data

        image = open_image(path, str(path))  # the header only: the pixels are not needed
        try:
            data = scene_data(image, str(path))
        finally:
            image.close()
        if data is None:
            raise SceneError(str(path), "carries no atmos scene in its header")
        return Scene.from_dict(data)
    return Scene.from_dict(read_json(path))


def example_scene(name: str, *, width: int = 320, height: int = 180, atmosphere: Atmosphere | None = None) -> Scene:
    """A ready-made scene of the ``earth`` preset (or of ``atmosphere``).

    Parameters
    ----------
    name
        ``"space"``: the whole planet from 21 896 km, the framing of the reference report's
        timing (disc ~800 px across at 1920×1080); ``"ground"``: the sky from 2 m above
        the surface at mid-morning; ``"sunset"``: the same view towards a sun on the horizon.
    width, height
        Image size in pixels.
    atmosphere
        Scene atmosphere; positions scale with its planet radius.

    Returns
    -------
    Scene
        Positions in km (planet-centred), the sun direction as a vector towards the sun, the
        default 16 view and 8 sun steps.

    Raises
    ------
    SceneError
        ``name`` is not one of ``"space"``, ``"ground"``, ``"sunset"``.

    Examples
    --------
    >>> import atmos
    >>> scene = atmos.example_scene("space", width=8, height=8)
    >>> scene.camera.width, scene.camera.height, float(scene.camera.fov_deg)
    (8, 8, 45.0)
    >>> float(scene.camera.position[2])  # 21 896 km from the centre of the 6360 km planet
    21896.0
    """
    atmosphere = atmosphere if atmosphere is not None else Atmosphere.from_preset("earth")
    R_p = float(atmosphere.planet_radius)
    R_a = float(atmosphere.atmosphere_radius)
    eye = R_p + 2e-3 * R_p / 6360.0  # 2 m above an Earth-sized planet
    if name == "space":
        camera = {"position": [0.0, 0.0, 21896.0 * R_p / 6360.0], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_deg": 45.0}
        sun = [1.0, 0.3, 0.5]
    elif name in ("ground", "sunset"):
        camera = {"position": [0.0, 0.0, eye], "look_at": [0.0, R_a - R_p, eye + 0.35 * (R_a - R_p)], "up": [0, 0, 1], "fov_deg": 70.0}
        sun = [0.4, 0.6, 0.7] if name == "ground" else [0.0, 1.0, 0.02]
    else:
        raise SceneError("scene", f"unknown example scene {name!r} (known: space, ground, sunset)")
    camera = Camera(**camera, width=width, height=height)
    return Scene(atmosphere=atmosphere, camera=camera, sun_direction=sun)


EXAMPLE_SCENES = ("space", "ground", "sunset")
