"""eha-fdd table: Tables 5.2/5.3 on the bench beside the thesis, plus the counterparts."""
from __future__ import annotations

import sys
from pathlib import Path


NAME = "table"
HELP = "Tables 5.2/5.3 on the bench, beside the thesis"


def add_arguments(parser) -> None:
    parser.add_argument("--out", metavar="DIR", help="also write table.md and table.csv there")
    parser.add_argument("--no-counterparts", action="store_true", help="only the thesis's 12 cases")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")


def main(args) -> int:
    """Tables 5.2/5.3 on the bench beside the thesis, plus the counterparts."""
    from ..io import param_file
    from ..studies.table import format_csv, format_markdown, run_table

    det_params, bench_params = param_file.load(args.params_file)
    results = run_table(det_params, bench_params, counterparts=not args.no_counterparts, workers=args.workers)
    md = format_markdown(results)
    sys.stdout.write(md)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.md").write_text(md)
        (out / "table.csv").write_text(format_csv(results))
    return 0
