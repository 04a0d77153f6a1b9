"""eha-fdd record: Live: record the contract topics into a new rosbag2 directory (live_io)."""
from __future__ import annotations

NAME = "record"
HELP = "live: record the contract topics into a rosbag2 recording"


def add_arguments(parser) -> None:
    parser.add_argument("out_dir", metavar="OUT_DIR", help="new recording directory (never overwritten)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: SIGINT/SIGTERM)")
    parser.add_argument("--topics", nargs="+", metavar="T", help="only these contract topics (default: all)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                        help="make what is written durable every S seconds: a hard kill or power cut "
                             "loses at most that much (default 1)")


def main(args) -> int:
    """Live: record the contract topics into a new rosbag2 directory (live_io)."""
    from ..ros.record_play import record

    return record(args.out_dir, duration_s=args.duration, topics=args.topics, storage=args.storage,
                  flush_interval_s=args.flush_interval)
