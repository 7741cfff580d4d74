"""``atmos limits``: every limit the commands enforce, as one table read from the constants
that enforce them (the README's resource policy is its output).

The limits live beside what they bound (image sizes in :mod:`atmos._camera`, step counts in
:mod:`atmos._render`, the viewer server's in :mod:`atmos._app._http`, the memory check in
:mod:`atmos._resources`); this module only gathers them, so it sits above all of them.
"""

from __future__ import annotations

__all__ = ["fit_limits", "limits", "limits_markdown"]


def limits() -> list[tuple[str, str, str]]:
    """The limits on what the renderer, its files and the viewer accept, as ``(what, limit,
    why)`` rows read from the constants that enforce them (``atmos limits`` prints them with
    the fit's, :func:`fit_limits`; the README's resource policy is that output).

    Examples
    --------
    >>> rows = limits()
    >>> any("JSON" in what for what, _, _ in rows)
    True
    """
    from .._camera import BYTES_PER_PIXEL, MAX_COORDINATE, MAX_IMAGE_SIDE, MAX_LOOK_ERROR, MAX_PIXELS
    from .._files import MAX_JSON_BYTES, MAX_JSON_DEPTH
    from .._glsl import MAX_GAUSS_SUN_STEPS, MAX_SUN_STEPS, MAX_VIEW_STEPS
    from .._render import MAX_GAUSS_STEPS, MAX_STEPS
    from ._http import HEAD_DEADLINE_S, MAX_CONNECTIONS, MAX_HEAD, WORKERS

    return [
        ("image side (`camera.width`, `camera.height`, `--width`, `--height`)", f"1 to {MAX_IMAGE_SIDE} pixels",
         "a whole number of pixels"),
        ("image size (width × height)", f"{MAX_PIXELS} pixels (2^{MAX_PIXELS.bit_length() - 1}; 8K UHD fits)",
         f"a render holds about {BYTES_PER_PIXEL} bytes per pixel in float32: {MAX_PIXELS * BYTES_PER_PIXEL / 2**30:.1f} GiB"),
        ("memory of a render", f"{BYTES_PER_PIXEL} bytes per pixel (float32; twice that in float64) ≤ `MemAvailable`",
         "refused up front, naming `camera`, instead of an allocation failure"),
        ("image files read", f"{MAX_PIXELS} pixels", "checked from the header before any pixel is decoded"),
        ("steps, `midpoint`", f"1 to {MAX_STEPS} view and sun steps", "the cost grows linearly with the steps (the accuracy benchmark's reference uses 4096×2048)"),
        ("steps, `gauss`", f"1 to {MAX_GAUSS_STEPS} view and sun steps",
         "its node table holds every rule up to the count (O(n⁴) to build); 16×8 is already at float32's floor"),
        ("steps, GLSL backend and viewer", f"{MAX_VIEW_STEPS} view, {MAX_SUN_STEPS} sun ({MAX_GAUSS_SUN_STEPS} for `gauss`)",
         "shader loop bounds"),
        ("JSON files (scenes, parameters, fit results)", f"{MAX_JSON_BYTES >> 20} MiB", "read in one bounded call (FIFOs too)"),
        ("JSON nesting (files and EXR headers)", f"{MAX_JSON_DEPTH} levels of arrays and objects",
         "checked before parsing, which recurses once per level (a scene needs 3)"),
        ("camera position and look_at", f"within {MAX_COORDINATE:g} km of the planet's centre",
         "float32 coordinates: the largest intermediate (about 8‖position‖²) stays finite"),
        ("camera look direction", f"the float32 and float64 look directions within {MAX_LOOK_ERROR:g} rad",
         "the renderer forms look_at − position in float32"),
        ("parameter values", "the schema's ranges (table above)",
         "chosen so that every float32 quantity derived from them (β = 4πK/λ⁴, radiance) stays finite"),
        ("`atmos view` server", f"{WORKERS} handler threads, {MAX_CONNECTIONS} connections, a {HEAD_DEADLINE_S:g} s deadline "
         f"for a request head of at most {MAX_HEAD >> 10} KiB", "slow or numerous clients cannot exhaust it ([docs/viewer.md](docs/viewer.md))"),
    ]


def fit_limits() -> list[tuple[str, str, str]]:
    """The limits of ``atmos fit``, as rows like :func:`limits`'s."""
    from fitting._problem import FIT_BYTES_PER_RAY

    from ._fit_cli import MAX_FIT_STEPS

    return [
        ("memory of a fit", f"{FIT_BYTES_PER_RAY} bytes per fitted pixel (padded to a power of two) ≤ `MemAvailable`",
         "the fit's peak memory per modelled ray, float64 (`benchmarks/cost.py`); refused naming `target`"),
        ("fit target and mask", "the size of the scene's camera", "compared from the image headers before any pixel is decoded"),
        ("`atmos fit --max-steps`", f"1 to {MAX_FIT_STEPS}", "a fit converges in tens of steps"),
    ]


def limits_markdown(rows) -> str:
    """``(what, limit, why)`` rows as a Markdown table."""
    lines = ["| what | limit | why |", "|---|---|---|"]
    lines += [f"| {what} | {limit} | {why} |" for what, limit, why in rows]
    return "\n".join(lines)
