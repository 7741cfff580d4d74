"""atmos: a differentiable renderer of planetary atmospheres.

Single scattering after O'Neil (GPU Gems 2, ch. 16) and Nishita 1993, in JAX: render images
from Python or the command line, differentiate them with respect to every parameter, and fit
parameters to images. The pipeline, module by module:

schema (``_schema``) → atmosphere pytree (``_atmosphere``) → camera (``_camera``) →
integrator (``_integrator``) → rendering (``_render``) → scenes and images (``_scene``,
``_image``) → fit (the ``fitting`` package) → export (``_glsl``, ``glsl/atmosphere.glsl``;
headless GL in ``_gl``) → view (``_viewer``, ``viewer/``) → command line (``_cli``).
"""

from ._devices import request_cpu_devices

request_cpu_devices()  # before anything runs on JAX's backend (see atmos._devices)

from ._atmosphere import Atmosphere, load_atmosphere, preset  # noqa: E402
from ._camera import PROJECTIONS, Camera, camera_rays, pixel_mask  # noqa: E402
from ._errors import ImageFileError, InputError, ParameterError, SceneError  # noqa: E402
from ._glsl import generate_shader  # noqa: E402
from ._image import read_image, write_image  # noqa: E402
from ._integrator import QUADRATURES, SCATTERINGS, phase_function  # noqa: E402
from ._render import render, render_rays  # noqa: E402
from ._scene import Scene, example_scene, load_scene  # noqa: E402
from ._schema import (  # noqa: E402
    PARAMETER_KEYS,
    PARAMETERS,
    PRESETS,
    FitBounds,
    Parameter,
    json_schema,
    markdown_table,
    parameter,
)
from ._sun import (  # noqa: E402
    PhotoMetadata,
    SunSpec,
    apply_photo_metadata,
    photo_metadata,
    solar_position,
    solar_spectrum,
    sun_direction_at,
    sun_direction_from_angles,
)

__version__ = "0.1.0"

__all__ = [
    "Atmosphere",
    "Camera",
    "FitBounds",
    "ImageFileError",
    "InputError",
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
    # the sun from a time and a place, its spectrum, a photo's metadata (atmos._sun)
    "PhotoMetadata",
    "SunSpec",
    "apply_photo_metadata",
    "photo_metadata",
    "solar_position",
    "solar_spectrum",
    "sun_direction_at",
    "sun_direction_from_angles",
]
