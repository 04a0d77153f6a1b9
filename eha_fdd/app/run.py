"""eha-fdd run: Live: bench, detector and evaluator over DDS on this machine; print the jam flag."""
from __future__ import annotations

NAME = "run"
HELP = "live: bench + detector + evaluator nodes, print the jam flag"


def add_arguments(parser) -> None:
    parser.add_argument("--case", type=int, default=5, choices=range(1, 13), metavar="N",
                        help="Table 5.1 case for the bench (default 5: jammed at 19.7 s)")
    parser.add_argument("--counterpart", action="store_true")
    parser.add_argument("--jam-at", type=float, metavar="STAMP_S", help="engage the lock at this stamp")
    parser.add_argument("--load", type=float, metavar="N", help="counter load [N] (free cases)")
    parser.add_argument("--duration", type=float, default=8.0, metavar="S",
                        help="wall time to run (default 8); Ctrl-C ends it early")
    parser.add_argument("--foxglove", type=int, nargs="?", const=8765, metavar="PORT",
                        help="also serve the signals to Foxglove on ws://127.0.0.1:PORT (default 8765)")


def main(args) -> int:
    """Live: bench, detector and evaluator over DDS on this machine; print the jam flag."""
    from ..ros.run import run

    # the bench's scenario lasts the whole run (Table 5.1 cases otherwise end at stamp 30 s)
    overrides = {"scenario.case": args.case, "scenario.counterpart": args.counterpart,
                 "scenario.duration_s": args.duration + 60.0}
    if args.jam_at is not None:
        overrides["scenario.jam_s"] = args.jam_at
    if args.load is not None:
        overrides["scenario.load_n"] = args.load
    print(f"eha-fdd run: bench (Table 5.1 case {args.case}{' counterpart' if args.counterpart else ''}), "
          f"detector, evaluator for {args.duration:g} s; stamps start at 17 s, motion at 20 s")
    result = run(args.params_file, args.duration, overrides, foxglove_port=args.foxglove)
    for name, (level, message, values) in sorted(result["diagnostics"].items()):
        keys = ", ".join(f"{k}={v}" for k, v in values.items() if v != "")
        print(f"  {name}: {level} {message} ({keys})")
    if result.get("interrupted"):
        print("interrupted (SIGINT): the run was cut short")
    print(f"jam: {result['jam']}")
    return 0
