"""atmos: a differentiable renderer of planetary atmospheres.

Single scattering after O'Neil (GPU Gems 2, ch. 16) and Nishita 1993, with absorption (Mie,
an ozone layer), a sunlit ground and every order of multiple scattering (after Hillaire
2020), in JAX: render images from Python or the command line, differentiate them with respect
to every parameter, fit parameters to images, and export an atmosphere as a shader or to a
game engine. The layers, each importing only from those
before it (``tests/test_layering.py`` checks it):

* the core, this package: schema (``_schema``) → atmosphere pytree (``_atmosphere``) → camera
  (``_camera``, ``_rays``) → integrator (``_integrator``) → rendering (``_render``) → scenes and images
  (``_scene``, ``_image``), the sun, photos and sky scans (``_sun``, ``_photo``, ``_sky_scan``), spectra and
  their colour (``_spectrum``) → export (``_glsl``,
  ``glsl/atmosphere.glsl``; headless GL in ``_gl``; engines in ``_engines``);
* :mod:`atmos.internal`, the core's helpers for the sibling library;
* the ``fitting`` library (least-squares fits through the renderer);
* the application layer, ``atmos._app``: the command line (``_cli``), batch runs (``_batch``)
  and the viewer's server (``_viewer``, ``_http``; its page in ``viewer/``). Nothing here
  imports it.
"""

from ._devices import request_cpu_devices

request_cpu_devices()  # before anything runs on JAX's backend (see atmos._devices)

from ._atmosphere import Atmosphere, load_atmosphere, preset  # noqa: E402
from ._camera import PROJECTIONS, Camera, camera_rays, pixel_mask  # noqa: E402
from ._errors import ImageFileError, InputError, ParameterError, SceneError  # noqa: E402
from ._glsl import generate_shader  # noqa: E402
from ._image import read_image, write_image  # noqa: E402
from ._integrator import QUADRATURES, SCATTERINGS, phase_function  # noqa: E402
from ._photo import PhotoMetadata, apply_photo_metadata, photo_metadata  # noqa: E402
from ._rays import Rays  # noqa: E402
from ._render import render, render_rays  # noqa: E402
from ._rgb import RGB_WAVELENGTHS, rgb_atmosphere  # noqa: E402
from ._scene import Scene, example_scene, load_scene  # noqa: E402
from ._schema import (  # noqa: E402
    MAX_CHANNELS,
    PARAMETER_KEYS,
    PARAMETERS,
    PRESETS,
    FitBounds,
    Parameter,
    json_schema,
    markdown_table,
    parameter,
)
from ._sky_scan import SkyScan, read_sky_scan  # noqa: E402
from ._spectrum import ozone_cross_section, solar_irradiance, spectrum_to_rgb, spectrum_to_rgb_matrix  # noqa: E402
from ._sun import (  # noqa: E402
    SunSpec,
    solar_position,
    solar_spectrum,
    sun_direction_at,
    sun_direction_from_angles,
)
from ._version import __version__ as __version__  # noqa: E402 (the package version, atmos.__version__)

__all__ = [
    "Atmosphere",
    "Camera",
    "FitBounds",
    "ImageFileError",
    "InputError",
    "MAX_CHANNELS",
    "PARAMETERS",
    "PARAMETER_KEYS",
    "PRESETS",
    "Parameter",
    "ParameterError",
    "Scene",
    "SceneError",
    "camera_rays",
    "pixel_mask",
    "PROJECTIONS",
    "example_scene",
    "generate_shader",
    "json_schema",
    "load_atmosphere",
    "load_scene",
    "markdown_table",
    "parameter",
    "phase_function",
    "QUADRATURES",
    "SCATTERINGS",
    "preset",
    "read_image",
    "render",
    "render_rays",
    "write_image",
    # the sun from a time and a place, its spectrum (atmos._sun), a photo's metadata (atmos._photo)
    "PhotoMetadata",
    "SunSpec",
    # rays in arbitrary directions (atmos._rays) and measured sky scans (atmos._sky_scan)
    "Rays",
    "SkyScan",
    "read_sky_scan",
    "apply_photo_metadata",
    "photo_metadata",
    "solar_position",
    "solar_spectrum",
    "sun_direction_at",
    "sun_direction_from_angles",
    # spectra at N wavelengths: the sun, ozone, and their colour (atmos._spectrum)
    "ozone_cross_section",
    "solar_irradiance",
    "spectrum_to_rgb",
    "spectrum_to_rgb_matrix",
    # a spectral atmosphere in the three channels of the real-time exports (atmos._rgb)
    "RGB_WAVELENGTHS",
    "rgb_atmosphere",
]
