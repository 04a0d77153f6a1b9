"""eha-fdd operating: delay against false-alarm rate for every method, the floor, and the CUSUM's stated rate."""
from __future__ import annotations

from pathlib import Path

from ..core.params import METHODS

NAME = "operating"
HELP = "operating characteristic: delay vs false-alarm rate per method, the physical floor, stated vs observed rate"


def add_calibration_arguments(parser) -> None:
    """The calibration runs' options, shared with eha-fdd tail-study (which reads the same cache)."""
    parser.add_argument("--calibration-runs", type=int, default=200,
                        help="free runs the CUSUM thresholds are calibrated on (default 200)")
    parser.add_argument("--calibration-seed", type=int, default=0,
                        help="first calibration seed (default 0); keep the calibration seeds apart from the "
                             "held-out ones, which are simulated from the same random scenarios")
    parser.add_argument("--free-end-s", type=float, default=24.0,
                        help="free runs are evaluated up to this stamp: 4 s of motion after the load (default 24)")
    parser.add_argument("--target-hours", type=float, default=1000.0,
                        help="target mean time between false alarms the CUSUM thresholds are set for (default "
                             "1000 h; each of the k CUSUMs for 1/k of its rate)")


def add_arguments(parser) -> None:
    add_calibration_arguments(parser)
    parser.add_argument("--free-runs", type=int, default=1000, help="held-out free runs (default 1000)")
    parser.add_argument("--jammed-runs", type=int, default=200, help="held-out jammed runs (default 200)")
    parser.add_argument("--seed", type=int, default=1000, help="first held-out seed (default 1000)")
    parser.add_argument("--method", action="append", choices=METHODS,
                        help="methods to compare (default thesis, stall, cusum and the configured one)")
    parser.add_argument("--cache", default="out/operating/cache", metavar="DIR",
                        help="simulated runs, kept: a second call re-evaluates without simulating")
    parser.add_argument("--out", default="out/operating", metavar="DIR")
    parser.add_argument("--workers", type=int, default=2)


def main(args) -> int:
    from ..core.spec import ParameterError
    from ..io import param_file
    from ..studies import operating

    calibration = range(args.calibration_seed, args.calibration_seed + args.calibration_runs)
    held_out = range(args.seed, args.seed + max(args.free_runs, args.jammed_runs))
    if calibration and held_out and calibration.start < held_out.stop and held_out.start < calibration.stop:
        raise ParameterError(f"--calibration-seed {args.calibration_seed}: calibration seeds {calibration.start}-"
                             f"{calibration.stop - 1} overlap the held-out seeds {held_out.start}-{held_out.stop - 1}")
    det_params, _ = param_file.load(args.params_file)
    cache = Path(args.cache)
    methods = args.method or list(dict.fromkeys(["thesis", "stall", "cusum", det_params.detection.method]))
    report = operating.study(det_params, cache, Path(args.out), methods,
                             calibration, range(args.seed, args.seed + args.free_runs),
                             range(args.seed, args.seed + args.jammed_runs), args.free_end_s, args.target_hours,
                             args.workers)
    print(report, end="")
    print(f"\nfigures and operating.json in {args.out}/")
    return 0
