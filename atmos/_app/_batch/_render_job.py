"""``atmos render-batch``'s job function: one image, as ``atmos render`` renders it."""

from __future__ import annotations

import os
import time
from pathlib import Path

__all__ = ["RENDER_JOB", "render_job"]

#: The import path of :func:`render_job`, as the batch engines take it.
RENDER_JOB = "atmos._app._batch._render_job:render_job"


def _scene_of(spec: dict):
    """The spec's scene with its options and parameter overrides applied (as ``atmos render``
    applies its options; the overrides replace the atmosphere's values)."""
    from ..._atmosphere import load_atmosphere
    from ..._scene import load_scene

    options = spec.get("options", {})
    scene = load_scene(spec["scene"])
    atmosphere = load_atmosphere(options["atmosphere"]) if options.get("atmosphere") else scene.atmosphere
    if spec.get("parameters"):
        atmosphere = atmosphere.replace(**spec["parameters"])
    changes = {"atmosphere": atmosphere}
    if options.get("width") is not None or options.get("height") is not None:
        changes["camera"] = scene.camera.resized(options.get("width"), options.get("height"))
    for name in ("view_steps", "sun_steps", "quadrature", "scattering"):
        if options.get(name) is not None:
            changes[name] = options[name]
    return scene.replace(**changes)


def render_job(spec: dict) -> dict:
    """Render one image of a batch and write it atomically (EXR: the scene in its header).

    Parameters
    ----------
    spec
        ``key``, ``scene`` (path), ``output`` (absolute path), ``options`` (``atmos render``'s
        by name) and ``parameters`` (schema key → value overriding the atmosphere).

    Returns
    -------
    dict
        The results-table row: ``key``, ``output``, ``success``, ``message``, ``seconds``
        (wall time: loading, compiling on a worker's first image of a shape, rendering,
        writing), ``worker`` (``ATMOS_BATCH_WORKER_ID``). Never raises: a failure is a row
        with ``success`` False and the error in ``message``.
    """
    from ..._errors import InputError

    start = time.perf_counter()
    row = {"key": spec.get("key"), "output": spec.get("output"), "success": False, "message": ""}
    try:
        options = spec.get("options", {})
        scene = _scene_of(spec)
        output = Path(spec["output"])
        output.parent.mkdir(parents=True, exist_ok=True)
        if options.get("backend") == "glsl":
            from ..._gl import render_scene_glsl

            radiance = render_scene_glsl(scene)
        else:
            radiance = scene.render()
        from ..._image import write_image

        write_image(output, radiance, scene=scene, exposure=options.get("exposure") or 1.0, field="output")
        row.update(success=True, message="rendered")
    except Exception as e:  # a job's failure is a row, never the batch's crash
        text = str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
        row["message"] = (text.strip().splitlines() or [type(e).__name__])[0]
    row["seconds"] = time.perf_counter() - start
    row["worker"] = os.environ.get("ATMOS_BATCH_WORKER_ID")
    return row
