"""A fit report: target | fit | residual | loss curve | parameter table, and ΔE2000.

ΔE2000 (CIE 2000, colour-science) compares target and fit as a viewer sees them: both are
exposed, clipped and sRGB-encoded exactly as ``atmos render -o X.png`` would write them, then
converted to CIE L*a*b* (D65).
"""

from __future__ import annotations

from pathlib import Path

import colour
import jax
import numpy as np

from atmos.internal import atomic_path, dumps_json, encode_srgb, finite_or_none, write_text_atomic

__all__ = ["delta_e_2000", "write_report"]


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


def write_report(folder, result, scene, target, *, exposure: float = 1.0, mask=None) -> dict:
    """Write ``report.png`` and ``report.json`` into ``folder``; returns the summary dict.

    ``scene`` is the fit's scene (camera, sun, step counts); the fitted image is rendered
    from it with the fitted atmosphere and exposure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    target = np.asarray(target, dtype=np.float64)[..., :3]
    with jax.enable_x64(True):  # the fit's own precision: float32 noise (~1e-5) would show as residual
        fitted = result.exposure * np.asarray(scene.replace(atmosphere=result.atmosphere).render(), dtype=np.float64)
    keep = np.ones(target.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    de = delta_e_2000(target, fitted, exposure)
    residual = np.linalg.norm(fitted - target, axis=-1)
    summary = {
        "delta_e_2000": {"mean": float(de[keep].mean()), "p95": float(np.percentile(de[keep], 95)), "max": float(de[keep].max())},
        "rms_residual": float(np.sqrt(np.mean(residual[keep] ** 2))),
        "success": result.success,
        "steps": result.steps,
        "loss": result.loss,
    }

    fig = plt.figure(figsize=(15, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 4, height_ratios=[1.0, 0.8])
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
    ax = fig.add_subplot(grid[1, :])
    ax.axis("off")
    rows = [[label, f"{v:.6g}", f"{s:.3g}", f"{s / abs(v):.2e}" if v else "–"] for label, v, s in zip(result.labels, result.values, result.uncertainty)]
    table = ax.table(cellText=rows, colLabels=["parameter", "value", "1σ", "1σ / value"], loc="upper center", cellLoc="right")
    table.scale(1, 1.4)
    de_text = summary["delta_e_2000"]
    ax.set_title(
        f"{'converged' if result.success else 'NOT converged: ' + result.message} in {result.steps} steps · "
        f"loss {result.loss:.3g} · ΔE2000 mean {de_text['mean']:.3g}, p95 {de_text['p95']:.3g}, max {de_text['max']:.3g}"
    )
    with atomic_path(folder / "report.png", "--report") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    write_text_atomic(folder / "report.json", dumps_json(finite_or_none(summary)), "--report")  # strict JSON: no NaN literals
    return summary
