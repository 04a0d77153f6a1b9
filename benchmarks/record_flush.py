"""What the recorder's bounded loss costs: its write path with a flush every second of the
stream beside rosbags' Writer as the recorder used it before (one chunk per MiB, one SQLite3
transaction for the whole recording).

    python benchmarks/record_flush.py [SECONDS]     (default 60: the 11 topics at 1 kHz the bench publishes)

The messages are Table 5.1 case 9 as ``eha-fdd simulate`` writes them (all 11 bench topics),
read into memory first, then written as the recorder writes what it receives: ``Writer.write``
per message, plus, in the flushed variant, ``io.reindex.resilient`` at the start and
``make_durable`` each time the log time passes a whole second (MCAP: chunk closed and fsynced;
SQLite3: WAL commit, synchronous=FULL). The files go to the temporary directory (here ext4,
so the fsyncs reach the disk; on a tmpfs they would cost nothing). Each variant runs ``REPEATS``
times, interleaved; the fastest run counts (the machine is shared). Figures: messages per second
of wall time, and the ratio.
"""
import os
import sys
import tempfile
import time
from pathlib import Path

from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from results import record

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.io import reindex
from eha_fdd.io.recordings import _typestore, write_recording

REPEATS = 3
FLUSH_S = 1.0


def messages(seconds: float, tmp: Path) -> tuple[list, list]:
    """([(topic, type)], [(connection index, log ns, raw)]) of ``seconds`` of case 9, all topics."""
    bag = write_recording(tmp / "source", simulate(with_(table_case(9), start_s=17.0, end_s=17.0 + seconds)))
    with Reader(bag) as reader:
        topics = [(c.topic, c.msgtype) for c in reader.connections]
        index = {c.id: k for k, c in enumerate(reader.connections)}
        return topics, [(index[c.id], log, raw) for c, log, raw in reader.messages()]


def write(out: Path, storage: str, topics: list, msgs: list, flush: bool) -> float:
    """Wall seconds to write ``msgs`` (and close) as the recorder does, with or without flushes."""
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    store = _typestore()
    t0 = time.perf_counter()
    writer = Writer(out, version=9, storage_plugin=plugin)
    writer.open()
    if flush:
        reindex.resilient(writer)
    conns = [writer.add_connection(t, mt, typestore=store) for t, mt in topics]
    next_flush = msgs[0][1] + FLUSH_S * 1e9
    for k, log, raw in msgs:
        if flush and log >= next_flush:
            reindex.make_durable(writer)
            next_flush += FLUSH_S * 1e9
        writer.write(conns[k], log, raw)
    (reindex.close if flush else Writer.close)(writer)
    return time.perf_counter() - t0


def main(argv: list[str]) -> None:
    no_record = "--no-record" in argv
    args = [a for a in argv if a != "--no-record"]
    seconds = float(args[0]) if args else 60.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        topics, msgs = messages(seconds, tmp)
        for storage in ("mcap", "sqlite3"):
            best = {False: float("inf"), True: float("inf")}
            for r in range(REPEATS):
                for flush in (False, True):
                    out = tmp / f"{storage}-{flush}-{r}"
                    best[flush] = min(best[flush], write(out, storage, topics, msgs, flush))
            plain, flushed = (len(msgs) / best[f] for f in (False, True))
            load = os.getloadavg()[0]
            ratio = flushed / plain
            print(f"{storage}: {len(msgs)} messages ({seconds:g} s of {len(topics)} topics): as before "
                  f"{plain:,.0f} msg/s, flushed every {FLUSH_S:g} s {flushed:,.0f} msg/s ({ratio:.2f}x; "
                  f"{flushed * seconds / len(msgs):.0f}x real time); load avg {load:.1f}")
            if not no_record:
                record("record_flush", f"recorder write path, flush every {FLUSH_S:g} s, {storage}", flushed,
                       "msg/s", "(cost measured)",
                       baseline=f"rosbags Writer as before (no flush): {plain:,.0f} msg/s",
                       ratio=f"{ratio:.2f}x the baseline; {flushed * seconds / len(msgs):.0f}x the 11-topic "
                             f"1 kHz stream; {seconds:g} s, best of {REPEATS}; load avg {load:.1f}")


if __name__ == "__main__":
    main(sys.argv[1:])
