"""eha-fdd reindex: rebuild a recording that was not closed (recorder killed, power cut), as ros2 bag reindex."""
from __future__ import annotations

import sys

NAME = "reindex"
HELP = "rebuild metadata.yaml and the storage index of a recording that was not closed"


def add_arguments(parser) -> None:
    parser.add_argument("bag_dir", metavar="BAG_DIR", help="the recording directory (the files it replaces are "
                                                           "kept in BAG_DIR/before-reindex/)")
    parser.add_argument("--force", action="store_true", help="rebuild a healthy recording too")


def main(args) -> int:
    """Rebuild the recording and print what was kept and what was dropped, one line on stderr."""
    from ..io.reindex import reindex

    r = reindex(args.bag_dir, force=args.force)
    notes = [f"dropped {len(r.dropped)} chunk{'s' * (len(r.dropped) != 1)} ({r.dropped_bytes} bytes: "
             f"{'; '.join(r.dropped)})"] if r.dropped else []
    notes += [*r.sidecars, f"originals in {r.originals}"]
    print(f"eha-fdd reindex: rebuilt {r.path} ({r.storage_id}, {r.file}): {r.messages} messages on {r.topics} "
          f"topics over {r.duration_ns / 1e9:.3f} s; " + "; ".join(notes), file=sys.stderr)
    return 0
