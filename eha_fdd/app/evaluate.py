"""eha-fdd evaluate: Monte-Carlo verification: N jammed + N free randomized bench runs per method."""
from __future__ import annotations

from pathlib import Path

from ..bench.params import STRESS_RIGS
from ..core.params import METHODS

NAME = "evaluate"
HELP = "Monte-Carlo verification on randomized bench runs"


def add_arguments(parser) -> None:
    from ..engine import add_arguments as engine_arguments

    parser.add_argument("--runs", type=int, default=200, help="jammed and as many free runs (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="first seed (runs are reproducible from it)")
    parser.add_argument("--method", action="append", choices=METHODS,
                        help="method(s) to compare on the same runs (default: the parameter file's)")
    parser.add_argument("--pressure-feedback", action="append", choices=("off", "on"),
                        help="observer.pressure_feedback; repeat to compare on the same runs (default: the file's)")
    parser.add_argument("--stress", choices=STRESS_RIGS, metavar="RIG",
                        help="run on a rig beyond the bench's spread: " + "; ".join(
                            f"{k}: {v}" for k, v in STRESS_RIGS.items()))
    parser.add_argument("--calibrate-runs", type=int, default=0, metavar="N",
                        help="first choose every threshold as 'eha-fdd calibrate' does, from N free runs of the "
                        "same rig (seeds from --calibration-seed), as a rig's own nominal recordings would")
    parser.add_argument("--calibration-seed", type=int, metavar="SEED",
                        help="first seed of the calibration runs (default: --seed + --runs, after the evaluated ones)")
    parser.add_argument("--out", default="out/evaluation", metavar="DIR")
    engine_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the summaries as one JSON object")


def main(args) -> int:
    """Monte-Carlo verification: N jammed + N free randomized bench runs per method."""
    import json
    import sys
    from dataclasses import replace

    from ..core.spec import ParameterError
    from ..engine import from_args
    from ..io import param_file
    from ..studies.evaluation import calibrate_on_bench, comparison_markdown, evaluate, failure_features, write_report

    det_params, bench_params = param_file.load(args.params_file)
    if args.runs < 1 or args.calibrate_runs < 0:
        raise ParameterError(f"--runs {args.runs}, --calibrate-runs {args.calibrate_runs}: "
                             "needs at least one run, and no negative calibration")
    engine = from_args(args)
    if args.calibrate_runs:
        seed = args.runs + args.seed if args.calibration_seed is None else args.calibration_seed
        if seed < args.seed + args.runs and args.seed < seed + args.calibrate_runs:
            # same seed, same run: a threshold calibrated on an evaluated run would be verified on itself
            raise ParameterError(f"--calibration-seed {seed}: calibration seeds {seed}-"
                                 f"{seed + args.calibrate_runs - 1} overlap the evaluated seeds {args.seed}-"
                                 f"{args.seed + args.runs - 1}")
        det_params, report = calibrate_on_bench(det_params, args.calibrate_runs, seed, bench_params, engine,
                                                args.stress)
        # (on stderr with --json: stdout is the one JSON object)
        print(f"calibrated on {args.calibrate_runs} free runs (seeds {seed}-{seed + args.calibrate_runs - 1}"
              f"{', rig ' + args.stress if args.stress else ''}): {report}\n", file=sys.stderr if args.json else None)
    names = args.method or [det_params.detection.method]
    feedback = args.pressure_feedback or [det_params.observer.pressure_feedback]
    methods = {m if len(feedback) == 1 else f"{m}-pressure-{pf}": replace(
        det_params, detection=replace(det_params.detection, method=m),
        observer=replace(det_params.observer, pressure_feedback=pf)) for m in names for pf in feedback}
    results = evaluate(args.runs, args.seed, methods, bench_params, engine=engine, stress=args.stress)
    out = Path(args.out)
    rig = f", rig {args.stress}" if args.stress else ""
    summaries = {m: write_report(r, out / m, f"method {m}: {args.runs} jammed + {args.runs} free runs, "
                                 f"seeds {args.seed}-{args.seed + args.runs - 1}{rig}") for m, r in results.items()}
    if args.json:
        print(json.dumps(summaries))
        return 0
    print(comparison_markdown(summaries), end="")
    for m, r in results.items():
        lines = failure_features(r)
        print(f"\n{m}: {len(lines)} failures" + "".join(f"\n  {ln}" for ln in lines[:20]))
    print(f"\nreports (runs.json, summary.md, evaluation.png) in {out}/<method>/")
    return 0
