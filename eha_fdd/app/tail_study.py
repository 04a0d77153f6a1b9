"""eha-fdd tail-study: which tail the CUSUM thresholds are fitted to, judged on cached calibration runs."""
from __future__ import annotations

from pathlib import Path

NAME = "tail-study"
HELP = ("the CUSUM tail rules' extrapolation error per e-fold and half-split spread on the calibration runs "
        "eha-fdd operating cached (tail_study.md, .json)")


def add_arguments(parser) -> None:
    parser.add_argument("--cache", default="out/operating/cache", metavar="DIR",
                        help="eha-fdd operating's cache: the runs are read from DIR/calibration, never simulated")
    from .operating import add_calibration_arguments

    add_calibration_arguments(parser)   # the half splits are compared at the thresholds for --target-hours
    parser.add_argument("--repeats", type=int, default=150, help="random 1/F samples per F (default 150)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", required=True, metavar="DIR")


def calibration_runs(det_params, cache: Path, seeds: range, free_end_s: float,
                     workers: int) -> tuple:
    """Each cached calibration run's excursion maxima per CUSUM (threshold name -> list of arrays
    [N*s]) and armed hours [h], evaluated as eha-fdd operating does.
    """
    from ..core.spec import ParameterError
    from ..studies import operating
    from ..studies.false_alarms import CUSUMS

    if not seeds:
        raise ParameterError("--calibration-runs: at least one run")
    where = cache / operating.CALIBRATION
    paths = [operating.cache_path(where, seed, False) for seed in seeds]
    missing = [p for p in paths if not p.exists()]
    if missing:
        raise ParameterError(f"cache '{where}': {len(missing)} of the {len(paths)} calibration runs "
                             f"are not cached (first {missing[0].name}); simulate them with eha-fdd operating "
                             f"--cache {cache} --calibration-runs {len(seeds)} --calibration-seed {seeds.start}")
    results = operating.evaluate_cache(paths, {"cusum": operating.with_method(det_params, "cusum")},
                                       operating.SCALES, free_end_s, workers)
    maxima, hours = {}, None
    for field, tau in CUSUMS:
        maxima[tau], hours = operating.excursions(results, field)
    return maxima, hours


def main(args) -> int:
    import json

    from ..core.pipeline import CUSUMS
    from ..core.spec import ParameterError
    from ..io import param_file
    from ..studies import tail_study
    from ..studies.false_alarms import share_hours

    if args.repeats < 1:
        raise ParameterError(f"--repeats {args.repeats}: at least 1")
    det_params, _ = param_file.load(args.params_file)
    seeds = range(args.calibration_seed, args.calibration_seed + args.calibration_runs)
    maxima, hours = calibration_runs(det_params, Path(args.cache), seeds, args.free_end_s, args.workers)
    result = tail_study.study(maxima, hours, share_hours(args.target_hours), args.repeats)
    result.update(cache=str(args.cache), calibration_seeds=[seeds.start, seeds.stop - 1])
    labels = {c.threshold: f"{getattr(det_params.detection, c.window):g} s" for c in CUSUMS}
    table = tail_study.markdown(result, labels)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tail_study.md").write_text(table)
    (out / "tail_study.json").write_text(json.dumps(result, indent=1) + "\n")
    print(table, end="")
    print(f"\ntail_study.md and tail_study.json in {out}/")
    return 0
