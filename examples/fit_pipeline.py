"""End to end: fit a synthetic target from the ``earth`` preset, report, export.

Takes a target from ``data_synthetic/`` (an EXR that carries its scene), fits K_R, K_M, g,
H_R and H_M starting from the ``earth`` preset, prints the parameters with their 1σ
uncertainties beside the truth, writes the report figure, and exports the fitted
atmosphere as FITTED.json and as a WebGL2 shader with the fitted values baked in.

    python examples/fit_pipeline.py --target terminator_dusk --out atmos-examples/fit
"""

import argparse
from pathlib import Path

import atmos
import fitting
from fitting._report import write_report

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"


def main(argv: list[str] | None = None) -> fitting.FitResult:
    """Run the example with command-line arguments ``argv`` (``sys.argv[1:]`` when None); return the fit."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", default="earth_limb_noon", help="a data_synthetic target name")
    parser.add_argument("--out", type=Path, default=Path("atmos-examples/fit"), help="output folder")
    args = parser.parse_args(argv)

    target, scene = atmos.read_image(DATA / f"{args.target}.exr")
    truth = atmos.load_atmosphere(DATA / f"{args.target}.truth.json")
    # The preset gives the starting K, g and H; the planet's geometry comes from the scene.
    start = truth.replace(**{k: getattr(atmos.preset("earth"), k) for k in fitting.DEFAULT_FREE})
    result = fitting.fit(target, scene.camera, scene.sun_direction, start)

    print(f"{args.target}: {'converged' if result.success else 'NOT converged'} in {result.steps} LM steps "
          f"({result.seconds:.1f} s, loss {result.loss:.3g})")
    print(f"{'parameter':<10} {'truth':>12} {'fitted':>12} {'1σ':>10}")
    for label, value, sigma in zip(result.labels, result.values, result.uncertainty):
        print(f"{label:<10} {float(getattr(truth, label)):>12.6g} {value:>12.6g} {sigma:>10.2g}")

    args.out.mkdir(parents=True, exist_ok=True)
    result.to_json(args.out / "fitted.json")
    summary = write_report(args.out / "report", result, scene, target)
    print(f"wrote {args.out / 'fitted.json'} and {args.out / 'report' / 'report.png'} "
          f"(ΔE2000 mean {summary['delta_e_2000']['mean']:.2g})")
    shader = atmos.generate_shader("webgl", result.atmosphere, baked=True)
    (args.out / "fitted.frag").write_text(shader, encoding="utf-8")
    print(f"wrote {args.out / 'fitted.frag'} (WebGL2 fragment shader with the fitted values baked in); "
          f"view it with: atmos view {args.out / 'fitted.json'}")
    return result


if __name__ == "__main__":
    main()
