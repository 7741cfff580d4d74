"""The Shadertoy export's entry point (a camera orbiting the planet, exposure, sRGB), and a harness
that wraps a Shadertoy image shader to compile and run it elsewhere."""

from __future__ import annotations

import math

import numpy as np

from .._atmosphere import Atmosphere
from ._literals import float_literal
from ._parameters import _values

#: Framing of the Shadertoy export: the ``space`` example scene's (camera at 21 896 km from an
#: Earth-sized planet, 45° vertical fov, sun (1, 0.3, 0.5)), the orbit speed in rad/s, 16×8 steps.
SHADERTOY_VIEW = {"distance": 21896.0 / 6360.0, "fov_deg": 45.0, "sun": (1.0, 0.3, 0.5), "orbit": 0.1,
                  "view_steps": 16, "sun_steps": 8, "exposure": 1.0}


def _shadertoy_main(atmosphere: Atmosphere | None) -> str:
    v = SHADERTOY_VIEW
    R_p = float(_values(atmosphere)["planet_radius"])
    sun = np.asarray(v["sun"], dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    sun_literal = "vec3(" + ", ".join(float_literal(c) for c in sun) + ")"
    return f"""
// ---- Shadertoy entry point ----

const int VIEW_STEPS = {v["view_steps"]};
const int SUN_STEPS = {v["sun_steps"]};
const float EXPOSURE = {float_literal(v["exposure"])};  // radiance multiplier before sRGB encoding
const vec3 SUN_DIRECTION = {sun_literal};  // unit, towards the sun
const float CAMERA_DISTANCE = {float_literal(v["distance"] * R_p)};  // from the planet's centre
const float TAN_HALF_FOV = {float_literal(math.tan(math.radians(v["fov_deg"]) / 2.0))};  // 45 degrees vertical
const float ORBIT_SPEED = {float_literal(v["orbit"])};  // radians per second about the y axis

// IEC 61966-2-1 sRGB transfer function of clamp(x, 0, 1) (as atmos's PNG output).
vec3 srgb_encode(vec3 linear) {{
  vec3 x = clamp(linear, 0.0, 1.0);
  vec3 low = 12.92 * x;
  vec3 high = 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055;
  return mix(low, high, step(vec3(0.0031308), x));
}}

void mainImage(out vec4 fragColor, in vec2 fragCoord) {{
  // A camera orbiting the planet in its equatorial (x, z) plane, looking at its centre, up +y;
  // at iTime = 0 it is atmos's "space" view from (0, 0, CAMERA_DISTANCE).
  float angle = ORBIT_SPEED * iTime;
  vec3 position = CAMERA_DISTANCE * vec3(sin(angle), 0.0, cos(angle));
  vec3 forward = -position / CAMERA_DISTANCE;
  vec3 right = normalize(cross(forward, vec3(0.0, 1.0, 0.0)));
  vec3 up = cross(right, forward);
  // fragCoord counts rows from the bottom, so v grows upwards as in atmos.camera_rays.
  float aspect = iResolution.x / iResolution.y;
  float u = (fragCoord.x / iResolution.x * 2.0 - 1.0) * TAN_HALF_FOV * aspect;
  float v = (fragCoord.y / iResolution.y * 2.0 - 1.0) * TAN_HALF_FOV;
  vec3 direction = normalize(forward + u * right + v * up);

  vec3 transmittance;
  vec3 radiance = integrate_ray(atmosphere_parameters(), position, direction, SUN_DIRECTION,
                                VIEW_STEPS, SUN_STEPS, transmittance);
  // Black space behind the atmosphere: radiance + transmittance * 0.
  fragColor = vec4(srgb_encode(EXPOSURE * radiance), 1.0);
}}
"""


def shadertoy_harness(source: str) -> str:
    """Wrap a Shadertoy image shader in a ``#version 300 es`` fragment shader with
    Shadertoy's uniforms and a ``main()`` that calls ``mainImage``, to compile it elsewhere."""
    return (
        "#version 300 es\n"
        "precision highp float;\nprecision highp int;\n"
        "uniform vec3 iResolution;\nuniform float iTime;\nuniform float iTimeDelta;\nuniform int iFrame;\n"
        "uniform vec4 iMouse;\nuniform vec4 iDate;\n"
        "out vec4 shadertoy_color;\n"
        "#line 1\n"
        f"{source}\n"
        "void main() { mainImage(shadertoy_color, gl_FragCoord.xy); }\n"
    )
