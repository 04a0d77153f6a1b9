"""``eha-fdd reindex`` on what a hard kill leaves on disk, without ROS.

A bag is written with the recorder's writer set-up (``io.reindex.resilient``/``make_durable``)
or rosbags' plain Writer, and its files are copied while it is still open: the copy is what a
SIGKILL leaves (the kernel has every byte written; nothing of the process's memory). The live
SIGKILL of ``eha-fdd record`` is in test_live_io.py.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from eha_fdd import contract
from eha_fdd.app import cli
from eha_fdd.io import reindex as rx
from eha_fdd.io.recordings import RecordingError, _typestore, read_recording

T0_NS = 50_000_000_000


class Recording:
    """A bag being written: the four inputs at 1 kHz stamps, log time = stamp."""

    def __init__(self, path: Path, storage: str, resilient: bool = True):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.store = _typestore()
        self.writer = Writer(path, version=9, storage_plugin={"mcap": StoragePlugin.MCAP,
                                                              "sqlite3": StoragePlugin.SQLITE3}[storage])
        self.writer.open()
        if resilient:
            rx.resilient(self.writer)
        else:   # rosbags' defaults, as the recorder wrote before: spill uncommitted pages early
            self.writer.storage.conn.execute("PRAGMA cache_size=5")
        self.conns = [(self.writer.add_connection(t.path, t.msgtype, typestore=self.store), t.field)
                      for t in contract.INPUTS]
        self.samples = 0

    def write(self, n: int) -> None:
        T = self.store.types
        for k in range(self.samples, self.samples + n):
            ns = T0_NS + k * 1_000_000
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="eha")
            for conn, fld in self.conns:
                arrays = dict(position=np.zeros(0), velocity=np.zeros(0), effort=np.zeros(0))
                arrays[fld] = np.array([1e-4 * k])
                msg = T["sensor_msgs/msg/JointState"](header=header, name=["eha"], **arrays)
                self.writer.write(conn, ns, self.store.serialize_cdr(msg, msg.__msgtype__))
        self.samples += n

    def killed(self, at: Path) -> Path:
        """A copy of the bag's files as they are now, then the writer dropped unclosed."""
        at.mkdir()
        for f in self.writer.path.iterdir():
            shutil.copy2(f, at / f.name)
        self.writer.abort()
        return at


def reindex_cli(path: Path, capsys, *extra) -> tuple[int, str]:
    code = cli.main(["reindex", str(path), *extra])
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    return code, err.strip()


def snapshot(path: Path) -> dict:
    return {p.relative_to(path): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def assert_readable(path: Path, samples: int) -> None:
    """metadata.yaml as the recorder writes it, the samples 0..samples-1, and every reader opens it."""
    from rosbags.rosbag2 import Reader

    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["message_count"] == 4 * samples
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]} == \
        {t.path: samples for t in contract.INPUTS}
    assert meta["starting_time"]["nanoseconds_since_epoch"] == T0_NS
    assert meta["duration"]["nanoseconds"] == (samples - 1) * 1_000_000
    s = read_recording(path)
    np.testing.assert_array_equal(s.stamp_ns, T0_NS + np.arange(samples) * 1_000_000)
    np.testing.assert_array_equal(s.position_m, 1e-4 * np.arange(samples))
    with Reader(path) as reader:
        assert sum(1 for _ in reader.messages()) == 4 * samples
        assert {c.digest for c in reader.connections} == {_typestore().hash_rihs01("sensor_msgs/msg/JointState")}
    if meta["storage_identifier"] == "mcap":
        from mcap.reader import make_reader

        with (path / meta["relative_file_paths"][0]).open("rb") as f:
            reader = make_reader(f)
            assert reader.get_summary().statistics.message_count == 4 * samples
            assert sum(1 for _ in reader.iter_messages()) == 4 * samples


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_killed_recording_is_rebuilt_with_every_flushed_sample(storage, tmp_path, capsys):
    rec = Recording(tmp_path / "live" / "B", storage)
    rec.write(1500)
    rx.make_durable(rec.writer)
    rec.write(300)              # written, never flushed: what the kill loses
    bag = rec.killed(tmp_path / "B")
    before = snapshot(bag)
    with pytest.raises(RecordingError, match=r"no metadata.yaml beside B\.(mcap|db3) .*`eha-fdd reindex .*B` "
                                             "can recover it"):
        read_recording(bag)

    code, line = reindex_cli(bag, capsys)
    assert code == 0
    assert line.startswith(f"eha-fdd reindex: rebuilt {bag} ({storage}, B.{'mcap' if storage == 'mcap' else 'db3'}): "
                           "6000 messages on 4 topics over 1.499 s;")
    assert line.endswith(f"originals in {bag / 'before-reindex'}")
    if storage == "sqlite3":
        assert "B.db3-wal: committed rows merged" in line
    assert_readable(bag, 1500)
    # the originals, byte for byte
    assert snapshot(bag / "before-reindex") == before
    assert sorted(p.name for p in bag.iterdir()) == sorted(["B." + ("mcap" if storage == "mcap" else "db3"),
                                                            "metadata.yaml", "before-reindex"])


def test_a_truncated_last_chunk_is_dropped_and_counted(tmp_path, capsys):
    rec = Recording(tmp_path / "live" / "B", "mcap")
    rec.write(1000)
    rx.make_durable(rec.writer)
    whole = rec.writer.storage.bio.tell()
    rec.write(1000)
    rx.make_durable(rec.writer)
    end = rec.writer.storage.bio.tell()
    bag = rec.killed(tmp_path / "B")
    cut = (whole + end) // 2    # inside the second chunk: the power went while it was written
    (bag / "B.mcap").write_bytes((bag / "B.mcap").read_bytes()[:cut])

    code, line = reindex_cli(bag, capsys)
    assert code == 0
    assert f"4000 messages on 4 topics over 0.999 s; dropped 1 chunk ({cut - whole} bytes: truncated chunk at " \
           f"byte {whole} ({cut - whole} of " in line
    assert_readable(bag, 1000)
    assert (bag / "before-reindex" / "B.mcap").stat().st_size == cut


def test_a_damaged_chunk_is_dropped_and_counted_and_the_next_kept(tmp_path, capsys):
    rec = Recording(tmp_path / "live" / "B", "mcap")
    ends = []
    for _ in range(3):
        rec.write(500)
        rx.make_durable(rec.writer)
        ends.append(rec.writer.storage.bio.tell())
    bag = rec.killed(tmp_path / "B")
    data = bytearray((bag / "B.mcap").read_bytes())
    # the second chunk's records length one short: its data no longer has the size it declares
    at = ends[0] + 9 + 32
    data[at:at + 8] = (int.from_bytes(data[at:at + 8], "little") - 1).to_bytes(8, "little")
    (bag / "B.mcap").write_bytes(bytes(data))

    code, line = reindex_cli(bag, capsys)
    assert code == 0
    assert "4000 messages on 4 topics over 1.499 s; dropped 1 chunk (" in line
    assert f"damaged chunk at byte {ends[0]} (ReaderError: Chunk size mismatch" in line
    s = read_recording(bag)
    np.testing.assert_array_equal(s.stamp_ns, T0_NS + np.r_[0:500, 1000:1500] * 1_000_000)


def test_a_hot_journal_is_rolled_back_to_what_was_committed(tmp_path, capsys):
    rec = Recording(tmp_path / "live" / "B", "sqlite3", resilient=False)
    rec.write(700)
    rec.writer.storage.conn.commit()
    rec.write(2000)             # spilled into B.db3 uncommitted, the originals of its pages in the journal
    bag = rec.killed(tmp_path / "B")
    assert (bag / "B.db3-journal").is_file()

    code, line = reindex_cli(bag, capsys)
    assert code == 0 and "B.db3-journal: uncommitted rows rolled back" in line
    assert_readable(bag, 700)
    assert sorted(p.name for p in (bag / "before-reindex").iterdir()) == ["B.db3", "B.db3-journal"]


def test_what_holds_no_complete_message_is_refused_and_left_alone(tmp_path, capsys):
    # the SQLite3 bag: everything in one transaction, never committed
    rec = Recording(tmp_path / "live" / "B", "sqlite3", resilient=False)
    rec.write(2000)
    never_committed = rec.killed(tmp_path / "never_committed")
    # an MCAP killed before its first chunk: the header only (the recorder flushes it at the start)
    rec = Recording(tmp_path / "live2" / "B", "mcap")
    rx.make_durable(rec.writer)
    rec.write(500)
    header_only = rec.killed(tmp_path / "header_only")
    rec = Recording(tmp_path / "live3" / "B", "mcap")
    nothing = rec.killed(tmp_path / "nothing")
    not_mcap = tmp_path / "not_mcap"
    not_mcap.mkdir()
    (not_mcap / "x.mcap").write_bytes(b"PK\x03\x04 a zip, renamed")
    not_db = tmp_path / "not_db"
    not_db.mkdir()
    (not_db / "x.db3").write_bytes(b"\0" * 100 + b"not a database" * 100)
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = {never_committed: "no complete message to recover", header_only: "no complete message to recover",
             nothing: "empty (written to before its first flush): nothing to recover",
             not_mcap: "not an MCAP file", not_db: "cannot be recovered",
             empty: "no storage file (*.mcap, *.db3) to reindex", tmp_path / "missing": "no such directory"}
    for bag, needle in cases.items():
        before = snapshot(bag) if bag.exists() else None
        code, line = reindex_cli(bag, capsys)
        assert code == 2 and line.startswith("eha-fdd: recording '") and needle in line, line
        assert (snapshot(bag) if bag.exists() else None) == before, bag


def test_a_healthy_bag_is_refused_unless_forced_and_originals_are_never_overwritten(tmp_path, capsys):
    rec = Recording(tmp_path / "B", "mcap")
    rec.write(400)
    rx.close(rec.writer)
    bag = tmp_path / "B"
    before = snapshot(bag)
    code, line = reindex_cli(bag, capsys)
    assert code == 2 and "healthy (metadata.yaml lists the 1600 messages its storage holds); --force" in line
    assert snapshot(bag) == before

    code, line = reindex_cli(bag, capsys, "--force")
    assert code == 0 and "1600 messages on 4 topics" in line
    assert_readable(bag, 400)
    assert snapshot(bag / "before-reindex") == before
    rebuilt = snapshot(bag)
    code, line = reindex_cli(bag, capsys, "--force")
    assert code == 2 and "before-reindex' exists (the originals of an earlier reindex); move it away first" in line
    assert snapshot(bag) == rebuilt


def test_a_closed_resilient_sqlite_bag_is_one_file(tmp_path):
    rec = Recording(tmp_path / "B", "sqlite3")
    rec.write(300)
    rx.make_durable(rec.writer)
    rec.write(300)
    rx.close(rec.writer)
    assert sorted(p.name for p in (tmp_path / "B").iterdir()) == ["B.db3", "metadata.yaml"]
    assert_readable(tmp_path / "B", 600)
