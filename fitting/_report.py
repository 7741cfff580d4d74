"""A fit report: target | fit | residual | loss curve | parameter table, the mask, and ΔE2000.

The target of :class:`atmos.Rays` (a measured sky scan: (n, C), one row per ray) is no
image: its report plots each channel's target and fit against the ray's index, and the
residual per ray, the masked rays in grey.

When the fit was masked, a panel shows the target with every masked pixel painted in its
reason's colour (a :class:`~fitting.MaskReport`'s first rule, or one colour for a plain bool
mask) and a legend with the pixel counts; parameters that ended at a fit bound are marked in
the table and named in the title.

ΔE2000 (CIE 2000, colour-science) compares target and fit as a viewer sees them: both are
exposed, clipped and sRGB-encoded exactly as ``atmos render -o X.png`` would write them, then
converted to CIE L*a*b* (D65).
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import colour
import jax
import numpy as np

from atmos import InputError
from atmos.internal import atomic_path, dumps_json, encode_srgb, finite_or_none, write_text_atomic

from ._masks import MASK_REASONS, MaskReport

__all__ = ["MASK_COLOURS", "delta_e_2000", "mask_overlay", "write_report"]

#: Overlay colours (sRGB in [0, 1]) of the mask reasons, and of a plain bool mask's "masked".
MASK_COLOURS = {
    "outside_image": (0.35, 0.35, 0.35),
    "below_horizon": (0.55, 0.35, 0.15),
    "sun_disc": (1.0, 0.85, 0.0),
    "saturated": (0.9, 0.1, 0.6),
    "masked": (0.1, 0.6, 0.9),
}

#: How much of a masked pixel's colour is the reason's (the rest is the target, dimmed).
_OVERLAY_OPACITY = 0.75


def delta_e_2000(target, fitted, exposure: float = 1.0) -> np.ndarray:
    """Per-pixel ΔE2000 between two linear images after exposure and sRGB display encoding."""
    labs = []
    for image in (target, fitted):
        display = np.clip(np.asarray(image, dtype=np.float64)[..., :3] * exposure, 0.0, 1.0)
        # Quantise like an 8-bit PNG so ΔE measures what a viewer would see.
        encoded = np.round(colour.cctf_encoding(display, function="sRGB") * 255) / 255
        xyz = colour.RGB_to_XYZ(encoded, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_decoding=True)
        labs.append(colour.XYZ_to_Lab(xyz))
    return np.asarray(colour.delta_E(labs[0], labs[1], method="CIE 2000"))


def _mask_reasons(mask, shape) -> tuple[np.ndarray, np.ndarray, list[tuple[str, int]]]:
    """Kept pixels, the (H, W) index into the legend's rows (0 = kept), and the legend rows
    ``(name, count)`` (the per-rule count: overlapping rules count a pixel in each)."""
    if isinstance(mask, MaskReport):
        counts = mask.counts
        return mask.mask, mask.reason_index(), [(name, counts[name]) for name in MASK_REASONS]
    keep = np.ones(shape, bool) if mask is None else np.asarray(mask, bool)
    return keep, (~keep).astype(np.int64), [("masked", int((~keep).sum()))]


def mask_overlay(target, mask, exposure: float = 1.0) -> np.ndarray:
    """The target as sRGB in [0, 1] with masked pixels painted in their reason's colour.

    Parameters
    ----------
    target
        (H, W, ≥3) linear image.
    mask
        A :class:`~fitting.MaskReport` (pixels coloured by their first rule, see
        :meth:`~fitting.MaskReport.reason_index`), an (H, W) bool array (True = kept), or None.
    exposure
        Display exposure, as for ``atmos render -o X.png``.

    Returns
    -------
    (H, W, 3) float array in [0, 1]: kept pixels exactly the sRGB-encoded target.
    """
    target = np.asarray(target, dtype=np.float64)[..., :3]
    _, index, legend = _mask_reasons(mask, target.shape[:2])
    image = encode_srgb(target, exposure) / 255.0
    for k, (name, _) in enumerate(legend, start=1):
        where = index == k
        image[where] = (1 - _OVERLAY_OPACITY) * 0.5 * image[where] + _OVERLAY_OPACITY * np.asarray(MASK_COLOURS[name])
    return image


def _ray_panels(fig, grid, target, fitted, keep, wavelengths) -> None:
    """The first row of a report of rays: each channel's target (dots) and fit (line) against
    the ray's index, and the fit − target per ray and channel; masked rays grey."""
    rays = np.arange(target.shape[0])
    colours = [f"C{c % 10}" for c in range(target.shape[-1])]
    labels = ([f"{1000 * w:.0f} nm" for w in wavelengths] if wavelengths.size == target.shape[-1]
              else [f"channel {c}" for c in range(target.shape[-1])])
    ax = fig.add_subplot(grid[0, 0:2])
    for c, (colour_, label) in enumerate(zip(colours, labels)):
        ax.plot(rays, fitted[:, c], "-", color=colour_, lw=1, label=f"fit {label}")
        ax.plot(rays[keep], target[keep, c], "o", color=colour_, ms=3, label=f"target {label}")
        ax.plot(rays[~keep], target[~keep, c], "o", color="0.7", ms=3)
    if np.all(target[keep] > 0) and np.all(fitted > 0):
        ax.set_yscale("log")
    ax.set_xlabel("ray")
    ax.set_ylabel("radiance")
    ax.set_title(f"target and fit ({int(keep.sum())} of {keep.size} rays fitted; masked in grey)")
    ax.legend(fontsize=7, ncol=2)
    ax = fig.add_subplot(grid[0, 2])
    for c, colour_ in enumerate(colours):
        ax.plot(rays[keep], (fitted - target)[keep, c], ".", color=colour_, ms=4)
        ax.plot(rays[~keep], (fitted - target)[~keep, c], ".", color="0.7", ms=4)
    ax.axhline(0.0, color="0.3", lw=0.8)
    ax.set_xlabel("ray")
    ax.set_title("fit − target (linear)")


def write_report(folder, result, scene, target, *, exposure: float | None = None, mask=None, at_bounds=None) -> dict:
    """Write ``report.png`` and ``report.json`` into ``folder``; returns the summary dict.

    Parameters
    ----------
    folder
        Output folder (created).
    result
        The :class:`~fitting.FitResult`. Its ``prediction`` (the fitted image with the
        nuisances applied) is shown as the fit where it has one; otherwise the image is
        rendered from ``scene`` with the fitted atmosphere and exposure.
    scene
        The fit's scene (camera, sun, step counts); only used where ``result`` has no
        prediction (None is fine for a fit of rays, whose result always has one).
    target
        (H, W, ≥3) linear image that was fitted, or the (n, C) radiance of the rays of
        :class:`atmos.Rays` (plotted per ray; ΔE2000 of its first three channels, None with
        fewer).
    exposure
        Display exposure for the images and ΔE2000. None (the default): 1 when the 99th
        percentile of the fitted pixels is at most 1 (a display-referred image), else one
        over it (a photograph's or sky model's absolute units would show white).
    mask
        The pixels fitted: a :class:`~fitting.MaskReport` (the report gains a panel with
        the masked pixels coloured by reason and their counts), an (H, W) bool array (True
        = fitted; a panel when any pixel is masked; (n,) for rays), or None (all pixels).
    at_bounds
        Labels of parameters that ended at a fit bound, marked in the table and named in the
        title; default ``result.at_bounds`` where the result has it, else none.

    Returns
    -------
    dict
        ``delta_e_2000`` (mean, p95, max over the fitted pixels), ``rms_residual``,
        ``success``, ``steps``, ``loss``, ``at_bounds`` and ``mask`` (kept, removed, the
        per-rule counts for a MaskReport) — also written as ``report.json``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    target = np.asarray(target, dtype=np.float64)
    rays = target.ndim == 2  # (n, C): the rays of atmos.Rays, every channel kept
    if not rays:
        target = target[..., :3]
    prediction = getattr(result, "prediction", None)
    if prediction is not None and np.shape(prediction)[:-1] == target.shape[:-1]:
        fitted = np.asarray(prediction, dtype=np.float64)[..., : target.shape[-1]]
    elif rays:
        raise InputError("result", f"has no prediction of shape {target.shape} like the target: a report of rays "
                         "shows the fit's prediction")
    else:
        with jax.enable_x64(True):  # the fit's own precision: float32 noise (~1e-5) would show as residual
            fitted = result.exposure * np.asarray(scene.replace(atmosphere=result.atmosphere).render(), dtype=np.float64)
    keep, _, legend = _mask_reasons(mask, target.shape[:-1])
    if not keep.any():
        keep = np.ones_like(keep)  # nothing was fitted: the statistics describe the whole image instead
    at_bounds = tuple(getattr(result, "at_bounds", ()) if at_bounds is None else at_bounds)
    show_mask = isinstance(mask, MaskReport) or not keep.all()
    if exposure is None:
        p99 = float(np.percentile(target[keep], 99))
        exposure = 1.0 / p99 if np.isfinite(p99) and p99 > 1.0 else 1.0
    de = delta_e_2000(target, fitted, exposure) if target.shape[-1] >= 3 else None
    residual = np.linalg.norm(fitted - target, axis=-1)
    summary = {
        "delta_e_2000": None if de is None else
        {"mean": float(de[keep].mean()), "p95": float(np.percentile(de[keep], 95)), "max": float(de[keep].max())},
        "rms_residual": float(np.sqrt(np.mean(residual[keep] ** 2))),
        "success": result.success,
        "steps": result.steps,
        "loss": result.loss,
        "at_bounds": list(at_bounds),
        "mask": mask.to_dict() if isinstance(mask, MaskReport) else {"kept": int(keep.sum()), "removed": int((~keep).sum())},
    }

    fig = plt.figure(figsize=(15, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 4, height_ratios=[1.0, 0.8])
    if rays:
        _ray_panels(fig, grid, target, fitted, keep, np.asarray(result.atmosphere.wavelengths, np.float64))
        show_mask = False  # the masked rays are grey in the panels themselves
    else:
        panels = [("target", encode_srgb(target, exposure)), ("fit", encode_srgb(fitted, exposure))]
        for k, (title, image) in enumerate(panels):
            ax = fig.add_subplot(grid[0, k])
            ax.imshow(image)
            ax.set_title(title)
            ax.axis("off")
        ax = fig.add_subplot(grid[0, 2])
        shown = ax.imshow(np.where(keep, residual, np.nan), cmap="magma")
        ax.set_title("|fit − target| (linear)")
        ax.axis("off")
        fig.colorbar(shown, ax=ax, shrink=0.8)
    ax = fig.add_subplot(grid[0, 3])
    losses = [h.loss for h in result.history]
    accepted = [h.accepted for h in result.history]
    steps = np.arange(len(losses))
    ax.semilogy(steps, losses, color="0.6", lw=1)
    ax.semilogy(steps[accepted], np.asarray(losses)[accepted], "o", ms=3, label="accepted")
    for k, start in enumerate(result.restarts):
        ax.axvline(start, color="0.3", ls="--", lw=0.8, label="restart with −g" if k == 0 else None)
    ax.set_xlabel("LM step")
    ax.set_ylabel("loss ½Σr²")
    ax.set_title("convergence")
    ax.legend()
    if show_mask:
        from matplotlib.patches import Patch

        ax = fig.add_subplot(grid[1, 0])
        ax.imshow(mask_overlay(target, mask, exposure))
        ax.set_title(f"mask: {int(keep.sum())} of {keep.size} pixels fitted")
        ax.axis("off")
        handles = [Patch(facecolor="none", edgecolor="0.3", label=f"fitted {int(keep.sum())}")]
        handles += [Patch(color=MASK_COLOURS[name], label=f"{name.replace('_', ' ')} {count}") for name, count in legend]
        # Below the image, so the legend never hides masked pixels.
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.02), fontsize=8, ncol=2, frameon=False)
    ax = fig.add_subplot(grid[1, 1:] if show_mask else grid[1, :])
    ax.axis("off")
    rows = [[label + (" (at bound)" if label in at_bounds else ""), f"{v:.6g}", f"{s:.3g}", f"{s / abs(v):.2e}" if v else "–"]
            for label, v, s in zip(result.labels, result.values, result.uncertainty)]
    table = ax.table(cellText=rows, colLabels=["parameter", "value", "1σ", "1σ / value"], loc="upper center", cellLoc="right")
    table.scale(1, 1.4)
    de_text = summary["delta_e_2000"]
    bounds_text = f" · at a bound: {', '.join(at_bounds)}" if at_bounds else ""
    # optimistix's messages run to several sentences: the first one, wrapped, fits the figure.
    status = "converged" if result.success else "NOT converged: " + result.message.split(". ")[0].rstrip(".")
    quality = (f"ΔE2000 mean {de_text['mean']:.3g}, p95 {de_text['p95']:.3g}, max {de_text['max']:.3g}" if de_text
               else f"RMS residual {summary['rms_residual']:.3g}")
    ax.set_title(textwrap.fill(f"{status} in {result.steps} steps · loss {result.loss:.3g} · {quality}" + bounds_text,
                               width=120))
    with atomic_path(folder / "report.png", "--report") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    write_text_atomic(folder / "report.json", dumps_json(finite_or_none(summary)), "--report")  # strict JSON: no NaN literals
    return summary
