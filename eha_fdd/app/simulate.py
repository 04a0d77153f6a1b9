"""eha-fdd simulate: Simulate one Table 5.1 case and write it as a contract recording plus ground truth."""
from __future__ import annotations

import sys
from pathlib import Path

from ..io.recordings import RecordingError

NAME = "simulate"
HELP = "simulate a Table 5.1 case into a rosbag2 recording"


def add_arguments(parser) -> None:
    parser.add_argument("--case", type=int, required=True, choices=range(1, 13), metavar="N")
    parser.add_argument("--counterpart", action="store_true", help="odd cases free at 14 kN, even jammed at 4 kN")
    parser.add_argument("--out", required=True, metavar="DIR", help="new recording directory (never overwritten)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--duration", type=float, metavar="S", help="seconds from the start (default: the case's 13 s)")
    parser.add_argument("--contract-only", action="store_true", help="only the required topics and /eha/load_force")
    parser.add_argument("--compress", action="store_true",
                        help="zstd, as rosbag2 does: MCAP chunk compression, SQLite3 file mode")


def main(args) -> int:
    """Simulate one Table 5.1 case and write it as a contract recording plus ground truth."""
    from dataclasses import asdict

    from ..io import param_file
    from ..bench.scenarios import table_case, with_
    from ..bench.simulate import simulate
    from ..io.recordings import write_recording

    _, bench_params = param_file.load(args.params_file)
    scenario = table_case(args.case, counterpart=args.counterpart)
    if args.duration is not None:
        scenario = with_(scenario, end_s=scenario.start_s + args.duration)
    out = Path(args.out)
    if out.exists():
        raise RecordingError(f"recording '{out}': already exists, not overwritten")
    sig = simulate(scenario, bench_params)
    truth = dict(scenario=asdict(scenario), jammed=scenario.jammed, jam_stamp=scenario.jam_s,
                 motion_start_stamp=scenario.motion_start_s,
                 note="jam_stamp: header.stamp (s) at which the mechanical lock engaged; null if free")
    write_recording(out, sig, storage=args.storage, ground_truth=truth, with_optional=not args.contract_only,
                    compress=args.compress)
    print(f"wrote {out} ({scenario.name}, {len(sig['t'])} samples, {args.storage})", file=sys.stderr)
    return 0
