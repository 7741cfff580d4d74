"""The process's headless OpenGL context: moderngl on EGL, made on first use.

With no display, ``moderngl.create_standalone_context(backend="egl")`` gives an OpenGL
context on whatever EGL driver is installed (on a CPU-only machine, Mesa's llvmpipe;
Debian packages ``libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri``). moderngl is imported only
when a context is first needed, so the rest of atmos works without it.
"""

from __future__ import annotations

import platform

from .._errors import InputError

#: The extension that ``ATMOS_EXACT_FMA`` needs (double-precision products in ``mad()``).
_FP64 = "GL_ARB_gpu_shader_fp64"
#: The context, once gl_context has made it.
_context = None


class GLUnavailableError(InputError):
    """No OpenGL context could be made (moderngl missing, or no working EGL driver)."""

    def __init__(self, reason: str):
        super().__init__("--backend glsl", reason)


def gl_context():
    """The process's headless moderngl context (made on first use, then reused).

    Raises
    ------
    GLUnavailableError
        If moderngl is not installed or EGL cannot create a context.
    """
    global _context
    if _context is None:
        try:
            import moderngl
        except ImportError:
            raise GLUnavailableError("needs moderngl (pip install moderngl)") from None
        try:
            _context = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as e:  # moderngl raises plain Exceptions for EGL failures
            first = (str(e).strip().splitlines() or ["unknown error"])[0]
            raise GLUnavailableError(
                f"cannot create a headless OpenGL context through EGL ({first}); "
                "install libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"
            ) from None
    return _context


def gl_info() -> dict[str, str]:
    """Vendor, renderer and version strings of the context."""
    info = gl_context().info
    return {k: str(info[k]) for k in ("GL_VENDOR", "GL_RENDERER", "GL_VERSION")}


def host_has_fma() -> bool:
    """Whether this CPU has fused multiply-add instructions (which XLA then uses)."""
    if platform.machine().lower() in ("aarch64", "arm64"):
        return True
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            return any(line.startswith("flags") and " fma" in line for line in f)
    except OSError:
        return False


def _exact_fma_default(target: str, exact_fma: bool | None) -> bool:
    fp64 = _FP64 in gl_context().extensions
    if exact_fma is None:
        return target == "glsl" and fp64 and host_has_fma()
    if exact_fma and (target != "glsl" or not fp64):
        raise InputError("exact_fma", f"needs the glsl target and {_FP64} (got {target!r}, "
                         f"{'with' if fp64 else 'without'} the extension)")
    return bool(exact_fma)
