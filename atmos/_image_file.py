"""Opening an image file, and the atmos scene its header may carry: what :mod:`atmos._image`
(pixels) and :mod:`atmos._scene` (a scene from an EXR) both need, below either of them.

An EXR written by atmos carries its whole scene as JSON in the header attribute
:data:`SCENE_ATTRIBUTE`; :func:`scene_data` reads that JSON back without decoding any pixel.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import OpenImageIO as oiio

from ._errors import ImageFileError
from ._files import loads_json

__all__ = ["SCENE_ATTRIBUTE", "first_line", "open_image", "scene_data"]

#: The EXR header attribute holding the scene of an image written by atmos (JSON text).
SCENE_ATTRIBUTE = "atmos:scene"


def first_line(text: str) -> str:
    """The first line of an OpenImageIO error message (``"unknown error"`` when there is none)."""
    text = (text or "unknown error").strip()
    return text.splitlines()[0] if text else "unknown error"


def open_image(path: Path, field: str):
    """An open :class:`OpenImageIO.ImageInput` of ``path`` (the caller closes it), or an
    :class:`ImageFileError` naming ``field`` when the file is missing, a folder or not an image."""
    if not path.exists():
        raise ImageFileError(field, "file does not exist")
    if path.is_dir():
        raise ImageFileError(field, "is a directory, expected an image")
    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise ImageFileError(field, f"is not a readable image ({first_line(oiio.geterror())})")
    return image


def scene_data(image, field: str) -> Any:
    """The parsed JSON of the open ``image``'s :data:`SCENE_ATTRIBUTE`, or None when it has none."""
    header = image.spec().getattribute(SCENE_ATTRIBUTE)
    if isinstance(header, str) and header:
        return loads_json(header, f"{field} header {SCENE_ATTRIBUTE}")
    return None
