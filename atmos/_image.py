"""Image files through OpenImageIO.

* Float formats (EXR, HDR) hold linear radiance as float32; an EXR written here carries the
  full scene as JSON in its header (attribute ``atmos:scene``), so it can be re-rendered and
  fitted without a separate scene file.
* 8-bit formats (PNG, JPEG, TIFF) hold ``sRGB(clip(exposure · radiance, 0, 1))``, with the
  IEC 61966-2-1 transfer function from colour-science; reading them decodes back to linear.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import colour
import numpy as np
import OpenImageIO as oiio

from ._errors import ImageFileError, InputError
from ._files import atomic_path, check_output_path, loads_json

__all__ = ["write_image", "read_image", "read_image_header", "ImageHeader", "check_image_format", "encode_srgb", "decode_srgb", "FLOAT_FORMATS", "DISPLAY_FORMATS"]

FLOAT_FORMATS = (".exr", ".hdr")
DISPLAY_FORMATS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
SCENE_ATTRIBUTE = "atmos:scene"


def encode_srgb(radiance, exposure: float = 1.0) -> np.ndarray:
    """Linear radiance to 8-bit sRGB: exposure, clip to [0, 1], sRGB transfer, round.

    Examples
    --------
    >>> encode_srgb(np.array([0.0, 0.5, 1.0, 2.0])).tolist()
    [0, 188, 255, 255]
    """
    linear = np.clip(np.asarray(radiance, dtype=np.float64) * exposure, 0.0, 1.0)
    return np.round(colour.cctf_encoding(linear, function="sRGB") * 255.0).astype(np.uint8)


def decode_srgb(values) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear (float32)."""
    return np.asarray(colour.cctf_decoding(np.asarray(values, dtype=np.float64), function="sRGB"), dtype=np.float32)


def check_image_format(path: Path, field: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in FLOAT_FORMATS + DISPLAY_FORMATS:
        known = ", ".join(FLOAT_FORMATS + DISPLAY_FORMATS)
        raise ImageFileError(field, f"unsupported image format {suffix or '(none)'!r} (known: {known})")
    return suffix


def write_image(
    path: str | os.PathLike,
    radiance,
    *,
    scene=None,
    exposure: float = 1.0,
    field: str = "output",
) -> Path:
    """Write an (H, W, 3) radiance image atomically.

    Parameters
    ----------
    path
        Destination; the extension selects the format (see the module docstring).
    radiance
        Linear RGB radiance, shape (H, W, 3) (or (H, W, C) for float formats).
    scene
        An :class:`atmos.Scene` stored in the header of float images.
    exposure
        Multiplier applied before sRGB encoding (display formats only), > 0.
    field
        Name used in error messages.
    """
    path = check_output_path(path, field)
    suffix = check_image_format(path, field)
    pixels = np.asarray(radiance, dtype=np.float32)
    if pixels.ndim != 3 or pixels.shape[0] < 1 or pixels.shape[1] < 1:
        raise ImageFileError(field, f"image must be (height, width, channels), got shape {pixels.shape}")
    if not np.isfinite(exposure) or exposure <= 0:
        raise InputError("exposure", f"must be a finite number > 0, got {exposure}")
    height, width, channels = pixels.shape
    if suffix in FLOAT_FORMATS:
        spec = oiio.ImageSpec(width, height, channels, oiio.FLOAT)
        data = pixels
    else:
        spec = oiio.ImageSpec(width, height, channels, oiio.UINT8)
        data = encode_srgb(pixels, exposure)
        spec.attribute("atmos:exposure", float(exposure))
    if scene is not None:
        spec.attribute(SCENE_ATTRIBUTE, json.dumps(scene.to_dict()))
    spec.attribute("Software", "atmos")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise ImageFileError(field, f"cannot write {path}: {oiio.geterror() or 'unknown error'}")
        try:
            if not out.write_image(np.ascontiguousarray(data)):
                raise ImageFileError(field, f"cannot write {path}: {out.geterror()}")
        finally:
            out.close()
    return path


@dataclasses.dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says, read without decoding its pixels.

    Attributes
    ----------
    width, height, channels
        Image size [pixels] and channel count.
    integer
        Whether the pixels are stored as integers (sRGB-encoded, decoded on reading).
    scene
        The :class:`atmos.Scene` stored by ``atmos render`` in the header, else ``None``.
    """

    width: int
    height: int
    channels: int
    integer: bool
    scene: Any

    @property
    def pixels(self) -> int:
        """``width × height``."""
        return self.width * self.height


def _open_image(path: Path, field: str):
    if not path.exists():
        raise ImageFileError(field, "file does not exist")
    if path.is_dir():
        raise ImageFileError(field, "is a directory, expected an image")
    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise ImageFileError(field, f"is not a readable image ({_first_line(oiio.geterror())})")
    return image


def _header(image, field: str) -> ImageHeader:
    from ._scene import Scene

    spec = image.spec()
    header = spec.getattribute(SCENE_ATTRIBUTE)
    scene = None
    if isinstance(header, str) and header:
        scene = Scene.from_dict(loads_json(header, f"{field} header {SCENE_ATTRIBUTE}"))
    return ImageHeader(width=spec.width, height=spec.height, channels=spec.nchannels,
                       integer=spec.format.basetype not in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE), scene=scene)


def read_image_header(path: str | os.PathLike, field: str | None = None) -> ImageHeader:
    """Size, channels and atmos scene of an image file, without decoding its pixels (cheap
    for any size: check an image before :func:`read_image` allocates it)."""
    path = Path(path)
    field = field or str(path)
    image = _open_image(path, field)
    try:
        return _header(image, field)
    finally:
        image.close()


def read_image(path: str | os.PathLike, field: str | None = None, *, max_pixels: int | None = None):
    """Read an image as linear float32 radiance.

    Parameters
    ----------
    path
        An image file in any format OpenImageIO reads.
    field
        Name used in error messages (default: the path).
    max_pixels
        Refuse (:class:`ImageFileError`) images with more pixels, from the header, before
        decoding; default :data:`atmos.MAX_PIXELS` (the largest camera), so that no image
        file can exhaust memory.

    Returns
    -------
    pixels
        (H, W, C) float32: float formats as stored, integer formats decoded from sRGB.
    scene
        The :class:`atmos.Scene` from the header of an image written by atmos, else ``None``.
    """
    from . import _camera

    path = Path(path)
    field = field or str(path)
    max_pixels = getattr(_camera, "MAX_PIXELS", 1 << 26) if max_pixels is None else max_pixels  # TODO(coordinator)
    image = _open_image(path, field)
    try:
        header = _header(image, field)
        if header.pixels > max_pixels:
            raise ImageFileError(field, f"has {header.width}×{header.height} pixels, more than the {max_pixels} allowed")
        pixels = image.read_image(oiio.FLOAT)
        if pixels is None:
            raise ImageFileError(field, f"cannot be read ({_first_line(image.geterror())})")
    finally:
        image.close()
    pixels = np.asarray(pixels, dtype=np.float32).reshape(header.height, header.width, header.channels)
    if header.integer:
        # OpenImageIO scales integers to [0, 1]; undo the sRGB transfer on colour channels.
        colour_channels = min(header.channels, 3)
        pixels[..., :colour_channels] = decode_srgb(pixels[..., :colour_channels])
    return pixels, header.scene


def _first_line(text: str) -> str:
    text = (text or "unknown error").strip()
    return text.splitlines()[0] if text else "unknown error"
