"""eha-fdd screen: Replay every recording under some directories; one JSON line each, resumable."""
from __future__ import annotations

import sys

NAME = "screen"
HELP = "screen every rosbag2 recording under ROOT...: one replay verdict per line (JSON lines), resumable"


def add_arguments(parser) -> None:
    from ..engine import add_arguments as engine_arguments

    parser.add_argument("roots", nargs="+", metavar="ROOT",
                        help="directories searched for recordings (symlinks followed)")
    parser.add_argument("--out", required=True, metavar="FILE.jsonl",
                        help="one line per recording, appended; recordings already in it are skipped")
    parser.add_argument("--summary", metavar="DIR", help="also write DIR/fleet.md, fleet.csv, fleet.png over FILE")
    engine_arguments(parser)


def main(args) -> int:
    """Replay every recording under the roots; one JSON line each, resumable."""
    from ..engine import from_args
    from ..io import param_file
    from ..io.screen import screen, summarise, write_summary

    det_params, _ = param_file.load(args.params_file)
    done = screen(args.roots, args.out, det_params, from_args(args))
    totals = summarise(done.lines)
    print(f"{done.found} recordings under {', '.join(args.roots)}: {done.found - done.skipped} screened, "
          f"{done.skipped} already in {args.out}; in the file: {totals['jammed']} jammed, {totals['free']} free, "
          f"{totals['errors']} errors, {totals['hours screened']:.3f} h", file=sys.stderr)
    if args.summary:
        paths = write_summary(done.lines, args.summary)
        print(f"wrote {', '.join(map(str, paths))}", file=sys.stderr)
    return 0
