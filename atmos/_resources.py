"""Limits that depend on the machine: the memory a job may use.

Fixed limits (image size, step counts, JSON depth) live beside what they bound; this module
adds the one that depends on where atmos runs (``atmos limits`` tables them all:
:mod:`atmos._app._limits`). A job whose estimated peak memory exceeds the
memory the kernel reports as available is refused up front with the estimate and the rule,
instead of dying minutes later in an allocation failure.
"""

from __future__ import annotations

from ._errors import InputError

__all__ = ["available_memory", "check_memory"]


def available_memory() -> int | None:
    """Bytes of memory available to a new job (``MemAvailable`` in ``/proc/meminfo``), or
    ``None`` where the system does not say (no limit is then applied).

    Examples
    --------
    >>> available_memory() is None or available_memory() > 0
    True
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def check_memory(need: float, field: str, what: str) -> None:
    """:class:`InputError` naming ``field`` if ``need`` bytes exceed the available memory.

    Parameters
    ----------
    need
        Estimated peak memory of the job [bytes].
    field
        The input that sets the size (``"camera"``, ``"target"``).
    what
        The job, for the message (``"a 8192×8192 render"``).

    Examples
    --------
    >>> from atmos.internal import check_memory
    >>> check_memory(1024, "camera", "a 16×16 render")  # a kibibyte is always there
    >>> check_memory(1e18, "camera", "an exabyte render")
    Traceback (most recent call last):
    atmos._errors.InputError: camera: an exabyte render needs about ... of memory, but only ... is available
    """
    available = available_memory()
    if available is not None and need > available:
        raise InputError(field, f"{what} needs about {_gib(need)} of memory, but only {_gib(available)} is available")
