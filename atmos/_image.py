"""Image files through OpenImageIO.

* Float formats (EXR, HDR) hold linear radiance as float32; an EXR written here carries the
  full scene as JSON in its header (attribute ``atmos:scene``), so it can be re-rendered and
  fitted without a separate scene file.
* 8-bit formats (PNG, JPEG, TIFF) hold ``sRGB(clip(exposure · radiance, 0, 1))``, with the
  IEC 61966-2-1 transfer function from colour-science; reading them decodes back to linear.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import zlib
from pathlib import Path
from typing import Any

import colour
import numpy as np
import OpenImageIO as oiio

from ._errors import ImageFileError, InputError
from ._files import atomic_path, check_output_path, disk_full, write_error_rule
from ._image_file import SCENE_ATTRIBUTE, first_line, open_image, scene_data

__all__ = ["write_image", "read_image", "read_image_header", "ImageHeader", "check_image_format", "encode_srgb", "decode_srgb", "FLOAT_FORMATS", "DISPLAY_FORMATS"]

FLOAT_FORMATS = (".exr", ".hdr")
DISPLAY_FORMATS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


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
    """Write an (H, W, 3) radiance image atomically (or a spectrum, (H, W, N)).

    Parameters
    ----------
    path
        Destination; the extension selects the format (see the module docstring).
    radiance
        Linear RGB radiance, shape (H, W, 3) (or (H, W, C) for float formats), in the
        renderer's units (relative to ``sun_intensity``, dimensionless); any finite values
        for float formats, clipped to [0, 1] after ``exposure`` for display formats.
    scene
        An :class:`atmos.Scene` stored in the header of float images. When its atmosphere
        has N ≠ 3 wavelengths and the image N channels, the image is a spectrum: a float
        image names its channels by wavelength (:func:`spectral_channel_names`), a display
        image holds its colour (:func:`atmos.spectrum_to_rgb`, linear sRGB, then encoded).
    exposure
        Multiplier applied before sRGB encoding (display formats only), > 0.
    field
        Name used in error messages.

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    ImageFileError
        Bad arguments, or the file cannot be written: every stage (creating, opening,
        writing, closing, ``fsync``, renaming) is checked, so a full disk is
        ``FIELD: cannot write PATH: REASON (existing file unchanged)``, never a truncated
        file or a traceback.

    Examples
    --------
    An EXR keeps float32 radiance exactly; a PNG keeps its sRGB encoding (8 bits).

    >>> import atmos, os, tempfile
    >>> import numpy as np
    >>> folder = tempfile.mkdtemp()
    >>> sky = np.full((8, 8, 3), 0.25, dtype=np.float32)
    >>> path = atmos.write_image(os.path.join(folder, "sky.exr"), sky)
    >>> pixels, scene = atmos.read_image(path)
    >>> bool(np.array_equal(pixels, sky)), scene
    (True, None)
    >>> pixels, _ = atmos.read_image(atmos.write_image(os.path.join(folder, "sky.png"), sky, exposure=2.0))
    >>> round(float(pixels[0, 0, 0]), 2)  # 0.25 × 2, sRGB-encoded in 8 bits and decoded
    0.5
    """
    path = check_output_path(path, field)
    suffix = check_image_format(path, field)
    pixels = np.asarray(radiance, dtype=np.float32)
    if pixels.ndim != 3 or pixels.shape[0] < 1 or pixels.shape[1] < 1:
        raise ImageFileError(field, f"image must be (height, width, channels), got shape {pixels.shape}")
    if not np.isfinite(exposure) or exposure <= 0:
        raise InputError("exposure", f"must be a finite number > 0, got {exposure}")
    height, width, channels = pixels.shape
    wavelengths = _spectral_wavelengths(scene, channels)
    if wavelengths is not None and suffix not in FLOAT_FORMATS:
        # A spectrum is shown as the colour it is: CIE 1931 → linear sRGB, then encoded.
        from ._spectrum import spectrum_to_rgb

        pixels = np.asarray(spectrum_to_rgb(pixels.astype(np.float64), wavelengths), dtype=np.float32)
        height, width, channels = pixels.shape
    if suffix in FLOAT_FORMATS:
        spec = oiio.ImageSpec(width, height, channels, oiio.FLOAT)
        if wavelengths is not None:
            spec.channelnames = tuple(spectral_channel_names(wavelengths))
        data = pixels
    else:
        spec = oiio.ImageSpec(width, height, channels, oiio.UINT8)
        data = encode_srgb(pixels, exposure)
        spec.attribute("atmos:exposure", float(exposure))
    if scene is not None:
        spec.attribute(SCENE_ATTRIBUTE, json.dumps(scene.to_dict()))
    spec.attribute("Software", "atmos")
    # No time stamp (OpenImageIO would add the write time, to the second): the same render
    # gives the same bytes.
    spec.attribute("DateTime", "")
    with atomic_path(path, field, ImageFileError) as tmp:

        def failed(message: str) -> ImageFileError:
            # OpenImageIO names the temporary file and drops errno: name the destination,
            # and say so when the disk is full (checked now, before the temporary file goes).
            oiio.geterror()  # clear the global message too, else OpenImageIO prints it at exit
            message = first_line(message).strip().replace(str(tmp), str(path))
            if disk_full(path.parent) and os.strerror(errno.ENOSPC) not in message:
                message += f" ({os.strerror(errno.ENOSPC)})"
            return ImageFileError(field, write_error_rule(path, message))

        if suffix in (".jpg", ".jpeg"):
            # libjpeg ends the process (exit 1, temporary file left) when a write fails while
            # OpenImageIO closes a JPEG: refuse up front when the raw pixels would not fit.
            _check_free_space(path, data.nbytes + (32 << 10), field)
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise failed(oiio.geterror())
        if not out.open(str(tmp), spec):
            raise failed(out.geterror() or oiio.geterror())
        # Each stage can fail by returning False or by only recording an error: a PNG on a
        # full disk writes "successfully" and records "Write error at position ...".
        try:
            written = out.write_image(np.ascontiguousarray(data))
            write_error = out.geterror()
        finally:
            closed = out.close()  # flushes the file (PNG data is written here)
        close_error = out.geterror()  # not decisive alone: TIFF closes record Exif complaints
        if not written or write_error:
            raise failed(write_error or "writing the pixels failed")
        if not closed:
            raise failed(close_error or oiio.geterror() or "closing the file failed")
        # Nor is a successful close: libpng drops the error of its last flush, so a PNG cut
        # short by a full disk closes cleanly. Read the file back before it replaces anything.
        problem = _unreadable(tmp, suffix, (width, height, channels))
        if problem:
            raise failed(close_error or f"the file written does not read back ({first_line(problem).strip()})")
        oiio.geterror()
    return path


def _check_free_space(path: Path, needed: int, field: str) -> None:
    try:
        stats = os.statvfs(path.parent)
    except (OSError, AttributeError):
        return
    free = stats.f_bavail * stats.f_frsize
    if free < needed:
        reason = f"{os.strerror(errno.ENOSPC)} ({free >> 10} KiB free, up to {needed >> 10} KiB needed)"
        raise ImageFileError(field, write_error_rule(path, reason))


def spectral_channel_names(wavelengths) -> list[str]:
    """The EXR channel names of a spectral image: ``L<nm>`` per wavelength [µm], as the sky
    scans' columns (``L440`` for 0.44 µm; tenths of a nanometre where needed, ``L440.5``).

    Examples
    --------
    >>> spectral_channel_names([0.44, 0.4405, 0.68])
    ['L440', 'L440.5', 'L680']
    """
    return [f"L{1000 * float(w):.1f}".removesuffix(".0") for w in np.asarray(wavelengths, np.float64)]


def _spectral_wavelengths(scene, channels: int):
    """The scene atmosphere's wavelengths [µm] when the image is a spectrum of them (as many
    channels, not 3: an RGB image keeps its R, G, B), else None."""
    if scene is None or channels == 3:
        return None
    wavelengths = np.asarray(scene.atmosphere.wavelengths, np.float64)
    return wavelengths if wavelengths.size == channels else None


def _png_complete(path: Path) -> bool:
    """Whether a PNG file is whole: signature, then chunks with intact CRCs up to IEND."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return False
    at = 8
    while at + 12 <= len(data):
        length = int.from_bytes(data[at : at + 4], "big")
        kind = data[at + 4 : at + 8]
        end = at + 12 + length
        if end > len(data) or zlib.crc32(data[at + 4 : end - 4]) != int.from_bytes(data[end - 4 : end], "big"):
            return False
        if kind == b"IEND":
            return True
        at = end
    return False


def _unreadable(path: Path, suffix: str, shape: tuple[int, int, int]) -> str:
    """Why a file just written is not a whole image of ``shape`` (width, height, channels), or "".

    PNGs are checked chunk by chunk first, since libpng prints its complaints about a cut
    file on stderr itself.
    """
    if suffix == ".png" and not _png_complete(path):
        return "cut short"
    image = oiio.ImageInput.open(str(path))
    if image is None:
        return oiio.geterror() or "not an image"
    try:
        spec = image.spec()
        if (spec.width, spec.height, spec.nchannels) != shape:
            return f"{spec.width}×{spec.height}×{spec.nchannels} instead of {shape[0]}×{shape[1]}×{shape[2]}"
        # The last row: present only in a whole file (and cheap to decode for EXR and TIFF).
        if image.read_scanline(spec.height - 1, 0, oiio.FLOAT) is None:
            return image.geterror() or "unreadable pixels"
        return ""
    finally:
        image.close()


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


def _header(image, field: str) -> ImageHeader:
    from ._scene import Scene

    spec = image.spec()
    data = scene_data(image, field)
    scene = None if data is None else Scene.from_dict(data)
    return ImageHeader(width=spec.width, height=spec.height, channels=spec.nchannels,
                       integer=spec.format.basetype not in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE), scene=scene)


def read_image_header(path: str | os.PathLike, field: str | None = None) -> ImageHeader:
    """Size, channels and atmos scene of an image file, without decoding its pixels (cheap
    for any size: check an image before :func:`read_image` allocates it).

    Parameters
    ----------
    path
        An image file in any format OpenImageIO reads.
    field
        Name used in error messages (default: the path).

    Returns
    -------
    ImageHeader
        Width and height [pixels], channel count, whether stored as integers, the scene.

    Raises
    ------
    ImageFileError
        The file is missing or not an image OpenImageIO can open.

    Examples
    --------
    >>> import atmos, os, tempfile
    >>> import numpy as np
    >>> scene = atmos.example_scene("ground", width=8, height=4)
    >>> path = atmos.write_image(os.path.join(tempfile.mkdtemp(), "sky.exr"), np.zeros((4, 8, 3)), scene=scene)
    >>> header = read_image_header(path)
    >>> header.width, header.height, header.channels, header.integer, header.scene.camera.width
    (8, 4, 3, False, 8)
    """
    path = Path(path)
    field = field or str(path)
    image = open_image(path, field)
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

    Raises
    ------
    ImageFileError
        The file is missing, unreadable, or has more than ``max_pixels`` pixels.

    Examples
    --------
    A round trip through an EXR, which carries the scene in its header:

    >>> import atmos, os, tempfile
    >>> import numpy as np
    >>> scene = atmos.example_scene("space", width=8, height=8)
    >>> path = atmos.write_image(os.path.join(tempfile.mkdtemp(), "space.exr"), np.ones((8, 8, 3)), scene=scene)
    >>> pixels, stored = atmos.read_image(path)
    >>> pixels.shape, pixels.dtype, stored.camera.fov_deg == scene.camera.fov_deg
    ((8, 8, 3), dtype('float32'), True)
    >>> atmos.read_image(path, max_pixels=16)
    Traceback (most recent call last):
    ...
    atmos._errors.ImageFileError: ...: has 8×8 pixels, more than the 16 allowed
    """
    from ._camera import MAX_PIXELS

    path = Path(path)
    field = field or str(path)
    max_pixels = MAX_PIXELS if max_pixels is None else max_pixels
    image = open_image(path, field)
    try:
        header = _header(image, field)
        if header.pixels > max_pixels:
            raise ImageFileError(field, f"has {header.width}×{header.height} pixels, more than the {max_pixels} allowed")
        pixels = image.read_image(oiio.FLOAT)
        if pixels is None:
            raise ImageFileError(field, f"cannot be read ({first_line(image.geterror())})")
    finally:
        image.close()
    pixels = np.asarray(pixels, dtype=np.float32).reshape(header.height, header.width, header.channels)
    if header.integer:
        # OpenImageIO scales integers to [0, 1]; undo the sRGB transfer on colour channels.
        colour_channels = min(header.channels, 3)
        pixels[..., :colour_channels] = decode_srgb(pixels[..., :colour_channels])
    return pixels, header.scene
