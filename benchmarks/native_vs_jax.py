"""atmos.render (JAX) against a hand-written C/OpenMP version and a NumPy version of the same scheme.

``benchmarks/native/atmos_native.c`` implements ``atmos._integrator.integrate_ray`` formula
for formula (float32; ``-DATMOS_DOUBLE`` for double). This script compiles it into a shared
library in a temporary directory (``gcc -O3 -march=native -ffast-math -fopenmp -shared -fPIC``),
loads it with ctypes and, on the reference space view of ``render_speed.py`` (camera at
(0, 0, 21 896) km looking at the centre, up (0, 1, 0), 45°, sun (1, 0.3, 0.5), earth preset,
16×8 steps), times

* C, float32, OpenMP with 2 threads and with 1 thread, on *all* camera rays (the C code
  skips the rays that miss the atmosphere itself);
* ``atmos.render`` (JAX, float32): the first call (compilation included) and the warm median;
* a vectorised NumPy version of the same scheme (float32, written below), on the rays that
  meet the atmosphere, in chunks to bound memory.

It then checks correctness on a subsample of hitting rays against ``atmos.render_rays`` in
float64 (``jax_enable_x64``): per ray, max_c |a − b| / max(max_c b, 1e-6 · max radiance).

    python benchmarks/native_vs_jax.py [--width 1920 --height 1080 --repeats 5] [--smoke]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

import atmos
import atmos.internal

SOURCE = Path(__file__).resolve().parent / "native" / "atmos_native.c"
VIEW_STEPS, SUN_STEPS = 16, 8
FLAGS_FAST = ("-O3", "-march=native", "-ffast-math", "-fopenmp", "-shared", "-fPIC")
FLAGS_STRICT = ("-O3", "-march=native", "-fopenmp", "-shared", "-fPIC")


# -- the C library -------------------------------------------------------------------------


def compile_library(directory: Path, name: str, flags: tuple[str, ...], double: bool = False) -> Path:
    """Compile ``atmos_native.c`` into ``directory/name`` with gcc and ``flags``."""
    out = directory / name
    cmd = ["gcc", "-std=c99", *flags, *(["-DATMOS_DOUBLE"] if double else []), str(SOURCE), "-o", str(out), "-lm"]
    subprocess.run(cmd, check=True)
    return out


class Native:
    """ctypes wrapper of one build of ``atmos_native.c``."""

    def __init__(self, path: Path):
        self.lib = ctypes.CDLL(str(path))
        self.lib.atmos_param_layout.restype = ctypes.c_char_p
        self.lib.atmos_param_count.restype = ctypes.c_int
        self.lib.atmos_real_size.restype = ctypes.c_int
        self.lib.atmos_set_num_threads.restype = ctypes.c_int
        self.lib.atmos_set_num_threads.argtypes = [ctypes.c_int]
        self.dtype = np.dtype(np.float64 if self.lib.atmos_real_size() == 8 else np.float32)
        ptr = ctypes.POINTER(ctypes.c_double if self.dtype == np.float64 else ctypes.c_float)
        self.lib.atmos_render.restype = None
        self.lib.atmos_render.argtypes = [ctypes.c_int, ptr, ptr, ptr, ptr, ctypes.c_int, ctypes.c_int, ptr]
        self.ptr = ptr

    def layout(self) -> str:
        return self.lib.atmos_param_layout().decode()

    def set_threads(self, n: int) -> int:
        return self.lib.atmos_set_num_threads(n)

    def render(self, params, origins, directions, sun, view_steps=VIEW_STEPS, sun_steps=SUN_STEPS) -> np.ndarray:
        """(N, 3) radiance; the inputs are converted to the build's precision first."""
        def arr(a):
            return np.ascontiguousarray(a, dtype=self.dtype)

        o, d, s, p = arr(origins), arr(directions), arr(sun), arr(params)
        out = np.empty((o.shape[0], 3), self.dtype)
        self.lib.atmos_render(o.shape[0], *(x.ctypes.data_as(self.ptr) for x in (o, d, s, p)),
                              view_steps, sun_steps, out.ctypes.data_as(self.ptr))
        return out


def schema_layout() -> str:
    """The packed parameter layout as derived from ``atmos.PARAMETERS``."""
    return ",".join(f"{p.key}:{int(np.prod(p.shape, dtype=int))}" for p in atmos.PARAMETERS)


def pack_params(atmosphere) -> np.ndarray:
    """The atmosphere's fields flattened in schema order (``atmos.PARAMETERS``), float64."""
    return np.concatenate([np.ravel(np.asarray(getattr(atmosphere, p.key), np.float64)) for p in atmos.PARAMETERS])


# -- NumPy: the same scheme, vectorised over rays ------------------------------------------


def numpy_render(atmosphere, origins, directions, sun, view_steps=VIEW_STEPS, sun_steps=SUN_STEPS,
                 dtype=np.float32, chunk=8192) -> np.ndarray:
    """(N, 3) radiance, ``integrate_ray``'s formulas on (rays, view samples[, sun samples]) arrays."""
    f = np.dtype(dtype).type
    R_p, R_a = f(atmosphere.planet_radius), f(atmosphere.atmosphere_radius)
    H_R, H_M, g = f(atmosphere.H_R), f(atmosphere.H_M), f(atmosphere.g)
    K_R = f(atmosphere.K_R) * np.asarray(atmosphere.wavelengths, dtype) ** f(-4.0)  # (3,)
    K_M = f(atmosphere.K_M)
    beta_R, beta_M = f(4.0 * np.pi) * K_R, f(4.0 * np.pi) * K_M
    I_s = np.asarray(atmosphere.sun_intensity, dtype)
    I_e = np.asarray(atmosphere.surface_color, dtype)
    s = np.asarray(sun, np.float64)
    s = (s / np.linalg.norm(s)).astype(dtype)
    mid_v = ((np.arange(view_steps, dtype=dtype) + f(0.5)) / f(view_steps))
    mid_s = ((np.arange(sun_steps, dtype=dtype) + f(0.5)) / f(sun_steps))

    def phase(mu, gg):
        g2 = gg * gg
        return f(1.5) * (f(1) - g2) / (f(2) + g2) * (f(1) + mu * mu) / (f(1) + g2 - f(2) * gg * mu) ** f(1.5)

    out = np.empty((origins.shape[0], 3), dtype)
    for start in range(0, origins.shape[0], chunk):
        o = np.asarray(origins[start:start + chunk], dtype)
        d = np.asarray(directions[start:start + chunk], dtype)
        b = np.einsum("ij,ij->i", o, d)
        r2 = np.einsum("ij,ij->i", o, o)
        disc = b * b - (r2 - R_a * R_a)
        hit_a = disc > 0
        root = np.sqrt(np.maximum(disc, f(0)))
        t_in, t_out = -b - root, -b + root
        hit_a &= t_out > 0
        disc_p = b * b - (r2 - R_p * R_p)
        t_ground = -b - np.sqrt(np.maximum(disc_p, f(0)))
        hit_p = hit_a & (disc_p > 0) & (t_ground > 0)
        t_near = np.maximum(t_in, f(0))
        length = np.where(hit_a, np.where(hit_p, t_ground, t_out) - t_near, f(0))
        ds = length / f(view_steps)

        x0 = o + t_near[:, None] * d
        b0 = np.einsum("ij,ij->i", x0, d)
        r2_x0 = np.einsum("ij,ij->i", x0, x0)
        t = length[:, None] * mid_v  # (C, V)
        r2_view = r2_x0[:, None] + t * (f(2) * b0[:, None] + t)
        h = np.sqrt(r2_view) - R_p
        rho_R, rho_M = np.exp(-h / H_R), np.exp(-h / H_M)
        view_R = ds[:, None] * (np.cumsum(rho_R, axis=1) - f(0.5) * rho_R)
        view_M = ds[:, None] * (np.cumsum(rho_M, axis=1) - f(0.5) * rho_M)

        mu = d @ s  # (C,)
        b_sun = (x0 @ s)[:, None] + t * mu[:, None]
        in_shadow = (b_sun < 0) & (b_sun * b_sun > r2_view - R_p * R_p)
        lit = hit_a[:, None] & ~in_shadow
        t_exit = -b_sun + np.sqrt(np.maximum(b_sun * b_sun - (r2_view - R_a * R_a), f(0)))
        sun_length = np.where(lit, np.maximum(t_exit, f(0)), f(0))
        t_sun = sun_length[..., None] * mid_s  # (C, V, S)
        h_sun = np.sqrt(r2_view[..., None] + t_sun * (f(2) * b_sun[..., None] + t_sun)) - R_p
        sun_ds = sun_length / f(sun_steps)
        sun_R = sun_ds * np.exp(-h_sun / H_R).sum(axis=-1)
        sun_M = sun_ds * np.exp(-h_sun / H_M).sum(axis=-1)

        tau = beta_R * (view_R + sun_R)[..., None] + beta_M * (view_M + sun_M)[..., None]  # (C, V, 3)
        attenuation = np.where(lit[..., None], np.exp(-tau), f(0))
        scattered_R = ds[:, None] * np.einsum("cv,cvk->ck", rho_R, attenuation)
        scattered_M = ds[:, None] * np.einsum("cv,cvk->ck", rho_M, attenuation)
        in_scattered = I_s * (K_R * phase(mu, f(0))[:, None] * scattered_R
                              + K_M * phase(mu, g)[:, None] * scattered_M)
        total = beta_R * (ds * rho_R.sum(axis=1))[:, None] + beta_M * (ds * rho_M.sum(axis=1))[:, None]
        surface = np.where(hit_p[:, None], I_e * np.exp(-total), f(0))
        out[start:start + chunk] = in_scattered + surface
    return out


# -- measurement ---------------------------------------------------------------------------


def hitting(origins: np.ndarray, directions: np.ndarray, radius: float) -> np.ndarray:
    """Rays whose closest approach ahead of the camera is inside the sphere (float64)."""
    o, d = origins.astype(np.float64), directions.astype(np.float64)
    b = np.einsum("ij,ij->i", o, d)
    return (b < 0) & (np.einsum("ij,ij->i", o, o) - b * b < radius * radius)


def wall(fn) -> float:
    start = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - start


def median_time(fn, repeats: int) -> float:
    return statistics.median(wall(fn) for _ in range(repeats))


def relative_errors(a: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(p99, max) over rays of max_c |a − ref| / max(max_c ref, 1e-6 · max ref)."""
    a, ref = np.asarray(a, np.float64), np.asarray(ref, np.float64)
    floor = 1e-6 * float(ref.max())
    rel = np.abs(a - ref).max(axis=1) / np.maximum(ref.max(axis=1), floor)
    return float(np.percentile(rel, 99)), float(rel.max())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per measurement (median; >= 1)")
    parser.add_argument("--check-rays", type=int, default=4096, help="hitting rays in the float64 check")
    parser.add_argument("--smoke", action="store_true", help="a tiny run (192×108, 1 repeat) to check the script")
    args = parser.parse_args(argv)
    if args.smoke:
        args.width, args.height, args.repeats, args.check_rays = 192, 108, 1, 512
    if shutil.which("gcc") is None:
        raise SystemExit("gcc not found: the C comparison needs it")

    atmosphere = atmos.preset("earth")
    # The reference report's framing (disc ~800 px across at 1080p): atmos.example_scene("space").
    scene = atmos.example_scene("space", width=args.width, height=args.height, atmosphere=atmosphere)
    camera = scene.camera
    sun = scene.sun_direction
    params = pack_params(atmosphere)
    if any(atmos.internal.Medium.of(atmosphere).physics):
        raise SystemExit("the C version is O'Neil's single scattering: K_MA, K_O, surface_albedo, "
                         "angstrom_exponent and g2_weight must be 0")

    with tempfile.TemporaryDirectory(prefix="atmos_native_") as tmp:
        tmp = Path(tmp)
        fast = Native(compile_library(tmp, "libatmos_fast.so", FLAGS_FAST))
        strict = Native(compile_library(tmp, "libatmos_strict.so", FLAGS_STRICT))
        double = Native(compile_library(tmp, "libatmos_double.so", FLAGS_FAST, double=True))
        if fast.layout() != schema_layout() or params.size != fast.lib.atmos_param_count():
            raise SystemExit(f"parameter layout mismatch: C {fast.layout()!r}, schema {schema_layout()!r}")

        origins, directions = (np.asarray(a).reshape(-1, 3).astype(np.float32) for a in atmos.camera_rays(camera))
        hit = hitting(origins, directions, float(atmosphere.atmosphere_radius))
        n_all, n_hit = origins.shape[0], int(hit.sum())

        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        gcc = subprocess.run(["gcc", "-dumpfullversion"], capture_output=True, text=True).stdout.strip()
        print(f"# atmos {atmos.__version__} ({git_revision()}) native vs JAX — {cpu_model()}")
        print(f"# nproc {cores}, python {platform.python_version()}, jax {jax.__version__}, numpy {np.__version__}, "
              f"gcc {gcc}, backend {jax.default_backend()}, load average at start {load_avg()}")
        print(f"# {args.width}×{args.height} space view = {n_all:,} rays, {n_hit:,} meet the atmosphere "
              f"({100 * n_hit / n_all:.1f}%); earth preset, {VIEW_STEPS}×{SUN_STEPS} steps; "
              f"C flags: {' '.join(FLAGS_FAST)}")

        # -- timings (float32) --
        rows = []

        def c_all(threads: int):
            fast.set_threads(threads)
            return lambda: fast.render(params, origins, directions, sun)

        for threads in (2, 1):
            fn = c_all(threads)
            first = wall(fn)
            rows.append((f"C float32, OpenMP {threads} thread{'s' if threads > 1 else ''}", first,
                         median_time(fn, args.repeats), args.repeats))
        fast.set_threads(cores)

        def jax_render():
            return atmos.render(atmosphere, camera, sun, view_steps=VIEW_STEPS, sun_steps=SUN_STEPS)

        first = wall(jax_render)
        runs = args.repeats if args.smoke else max(args.repeats, 5)
        rows.append(("atmos.render (JAX float32)", first, median_time(jax_render, runs), runs))

        def numpy_all():
            mask = hitting(origins, directions, float(atmosphere.atmosphere_radius))
            out = np.zeros((n_all, 3), np.float32)
            out[mask] = numpy_render(atmosphere, origins[mask], directions[mask], sun)
            return out

        first = wall(numpy_all)
        runs = args.repeats if args.smoke else max(args.repeats, 3)
        rows.append(("NumPy float32 (hitting rays, chunks of 8192)", first, median_time(numpy_all, runs), runs))
        load_after = load_avg()

        # -- correctness against float64 JAX on a subsample of hitting rays --
        rng = np.random.default_rng(0)
        index = np.flatnonzero(hit)
        index = np.sort(rng.choice(index, size=min(args.check_rays, index.size), replace=False))
        o_s, d_s = origins[index], directions[index]
        jax32 = np.asarray(atmos.render_rays(atmosphere, o_s, d_s, sun, view_steps=VIEW_STEPS, sun_steps=SUN_STEPS))
        candidates = {
            "C float32 (-ffast-math)": fast.render(params, o_s, d_s, sun),
            "C float32 (no -ffast-math)": strict.render(params, o_s, d_s, sun),
            "C double (-DATMOS_DOUBLE, -ffast-math)": double.render(params, o_s, d_s, sun),
            "NumPy float32": numpy_render(atmosphere, o_s, d_s, sun),
            "atmos.render_rays JAX float32": jax32,
        }
        jax.config.update("jax_enable_x64", True)
        try:
            reference = np.asarray(atmos.render_rays(atmosphere, o_s.astype(np.float64), d_s.astype(np.float64), sun,
                                                     view_steps=VIEW_STEPS, sun_steps=SUN_STEPS))
        finally:
            jax.config.update("jax_enable_x64", False)
        assert reference.dtype == np.float64

    print()
    header = ("implementation", "first run s", "runs", "median s", "Mrays/s (all pixels)")
    print("| " + " | ".join(header) + " |")
    print("|:---|" + "|".join("---:" for _ in header[1:]) + "|")
    for name, first, median, runs in rows:
        print(f"| {name} | {first:.3f} | {runs} | {median:.3f} | {n_all / median / 1e6:.2f} |")
    c2, c1, jx, npy = (median for _, _, median, _ in rows)
    print()
    print(f"JAX / C(2 threads) = {jx / c2:.2f}×   JAX / C(1 thread) = {jx / c1:.2f}×   "
          f"NumPy / C(2 threads) = {npy / c2:.2f}×   NumPy / C(1 thread) = {npy / c1:.2f}×   "
          f"C 1→2 threads speed-up = {c1 / c2:.2f}×")
    print()
    print(f"Correctness on {index.size:,} random hitting rays vs atmos.render_rays float64 "
          f"(relative per ray = max_c |a−b| / max(max_c b, 1e-6·max radiance)):")
    print()
    print("| implementation | p99 rel. diff | max rel. diff |")
    print("|:---|---:|---:|")
    for name, values in candidates.items():
        p99, worst = relative_errors(values, reference)
        print(f"| {name} | {p99:.2e} | {worst:.2e} |")
    print()
    print(f"# load average at end {load_after} (1/5/15 min); other processes on the machine inflate timings.")
    print("# C timings: the ctypes call on all camera rays (misses skipped inside C), rays precomputed;")
    print("# JAX: the whole atmos.render (camera rays, hit test, 16 384-ray tiles, host copies);")
    print("# NumPy: hit test + the hitting rays + scatter into the image.")


if __name__ == "__main__":
    main()
