"""eha-fdd worst-case: Worst-case search for false alarms over free bench runs, per method."""
from __future__ import annotations

import sys
from pathlib import Path

from ..core.params import METHODS
from ..core.spec import ParameterError

NAME = "worst-case"
HELP = "search the free bench runs for the one closest to a false alarm"


def add_arguments(parser) -> None:
    from ..engine import add_arguments as engine_arguments

    parser.add_argument("--method", action="append", choices=METHODS,
                        help="method(s) to search for (default: the parameter file's)")
    parser.add_argument("--budget", type=int, default=200, help="simulated runs in all (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random stage (the search follows from it)")
    parser.add_argument("--out", default="out/worst-case", metavar="DIR")
    engine_arguments(parser)


def main(args) -> int:
    """Worst-case search for false alarms over free bench runs, per method."""
    from dataclasses import replace

    from ..engine import from_args
    from ..io import param_file
    from ..studies.worst_case import search, worst_markdown, write_report

    det_params, bench_params = param_file.load(args.params_file)
    names = args.method or [det_params.detection.method]
    methods = {m: replace(det_params, detection=replace(det_params.detection, method=m)) for m in names}
    if args.budget < 1:
        raise ParameterError(f"--budget {args.budget}: needs at least one run")
    log = (lambda msg: print(f"  {msg}", file=sys.stderr, flush=True)) if sys.stderr.isatty() else None
    records = search(methods, args.budget, args.seed, bench_params, engine=from_args(args), log=log)
    out = Path(args.out)
    worst = write_report(records, methods, out, args.budget, args.seed)
    print(worst_markdown(worst), end="")
    print(f"\n{len(records)} runs; report (worst_case.json, worst_case.md, worst_case.png) in {out}/")
    return 0
