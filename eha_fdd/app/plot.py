"""eha-fdd plot: Thesis-style figures (Figs. 5.23-5.28) of a jammed/free case pair."""
from __future__ import annotations

import sys
from pathlib import Path


NAME = "plot"
HELP = "thesis-style figures of a case pair (PNG)"


def add_arguments(parser) -> None:
    parser.add_argument("--case", type=int, required=True, choices=range(1, 13), metavar="N")
    parser.add_argument("--counterpart", action="store_true", help="plot the counterpart pair instead")
    parser.add_argument("--out", default="out", metavar="DIR")


def main(args) -> int:
    """Thesis-style figures (Figs. 5.23-5.28) of a jammed/free case pair."""
    from ..io import param_file
    from ..studies.plots import plot_case_pair

    det_params, bench_params = param_file.load(args.params_file)
    path = plot_case_pair(args.case, det_params, bench_params, Path(args.out), counterpart=args.counterpart)
    print(f"wrote {path}", file=sys.stderr)
    return 0
