"""A recording that survives a hard kill: bounded loss while writing, ``reindex`` afterwards.

Writing. rosbags' Writer has no flush: its MCAP storage keeps the open chunk in memory (closed
at 1 MiB) and writes the summary and footer only at close; its SQLite3 storage holds the whole
recording in one transaction, committed at close. So a SIGKILL loses everything on SQLite3 (the
hot journal rolls it back) and leaves an MCAP without footer. ``resilient`` and ``make_durable``
drive the storage objects the Writer exposes (``writer.storage``): SQLite3 writes in WAL mode,
rosbag2's ``resilient`` preset, with ``synchronous=FULL`` so a commit also survives a power cut;
``make_durable`` commits. On MCAP it closes the chunk (its message indexes follow it), flushes
and fsyncs the file. After a kill the storage file holds every message written before the last
``make_durable``.

Recovering. ``reindex`` does what ``ros2 bag reindex`` does, for rosbags' readers too: it reads
the storage file itself and rebuilds ``metadata.yaml`` (topics, types, counts, start, duration,
storage id, rosbag2 version 9 as the recorder writes). rosbags opens an MCAP only with its
footer and a SQLite3 file only without its WAL, so the storage is rewritten with the recorder's
own Writer: MCAP from every complete chunk (a truncated or damaged one is dropped and counted),
SQLite3 from a copy opened by SQLite, which merges a WAL and rolls a hot journal back. The files
it replaces (storage, WAL or journal, an old metadata.yaml) are moved to ``BAG/before-reindex/``,
never overwritten; a healthy bag is refused unless forced.
"""
from __future__ import annotations

import os
import shutil
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .recordings import SQLITE_SIDECARS, STORAGE_IDS, RecordingError, storage_files, unreadable

ORIGINALS = "before-reindex"            # where reindex keeps the files it replaces
_WORK = ".reindex-work"                 # reindex's scratch directory inside the bag, removed after
_MAGIC = b"\x89MCAP0\r\n"


def resilient(writer) -> None:
    """Set up a just-opened rosbags Writer for ``make_durable`` (SQLite3: WAL, synchronous=FULL)."""
    conn = getattr(writer.storage, "conn", None)
    if conn is not None:
        mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode != "wal":
            raise RecordingError(f"recording '{writer.path}': SQLite3 refused WAL mode (journal mode {mode})")
        conn.execute("PRAGMA synchronous=FULL")


def make_durable(writer) -> None:
    """Make everything written so far survive a kill of this process (and a power cut, where the
    disk honours fsync): SQLite3 commits, MCAP closes the open chunk and fsyncs.
    """
    storage = writer.storage
    conn = getattr(storage, "conn", None)
    try:
        if conn is not None:
            conn.commit()
        else:
            if storage.chunk.msgs:   # schemas and channels alone wait for the first message
                storage.close_chunk()
            storage.bio.flush()
            os.fsync(storage.bio.fileno())
    except sqlite3.Error as exc:
        raise RecordingError(f"recording '{writer.path}': commit failed ({exc})") from None
    dirfd = os.open(writer.path, os.O_RDONLY)   # the new files' directory entries
    try:
        os.fsync(dirfd)
    finally:
        os.close(dirfd)


def close(writer) -> None:
    """Close a ``resilient`` Writer; SQLite3 back in rollback-journal mode first, so the closed
    bag is one file like any other.
    """
    conn = getattr(writer.storage, "conn", None)
    if conn is not None:
        conn.commit()
        conn.execute("PRAGMA journal_mode=DELETE")
    writer.close()


@dataclass
class Reindexed:
    """What ``reindex`` rebuilt."""

    path: Path
    storage_id: str
    file: str                     # the storage file's name
    messages: int
    topics: int                   # topics with at least one message
    start_ns: int
    duration_ns: int
    originals: Path               # where the replaced files are
    dropped: list[str]            # MCAP: each truncated or damaged chunk left out, and why
    dropped_bytes: int
    sidecars: list[str]           # SQLite3: the WAL merged, the journal rolled back


def reindex(bag_dir: str | Path, force: bool = False) -> Reindexed:
    """Rebuild a recording's metadata.yaml and storage index from its storage file; see the module.
    RecordingError (one line, naming the file) when it cannot or should not.
    """
    path = Path(bag_dir)
    if not path.is_dir():
        raise RecordingError(f"recording '{path}': no such directory")
    files = storage_files(path)
    if not files:
        raise RecordingError(f"recording '{path}': no storage file (*.mcap, *.db3) to reindex")
    if len(files) > 1:
        raise RecordingError(f"recording '{path}': {len(files)} storage files ({', '.join(f.name for f in files)}); "
                             "reindex rebuilds a one-file recording")
    original = files[0]
    storage_id = STORAGE_IDS[original.suffix]
    sidecars = [p for s in SQLITE_SIDECARS if (p := original.with_name(original.name + s)).exists()]
    originals = path / ORIGINALS
    if originals.exists():
        raise RecordingError(f"recording '{path}': '{originals}' exists (the originals of an earlier reindex); "
                             "move it away first")
    if not force and not sidecars and (healthy := _healthy(path)):
        raise RecordingError(f"recording '{path}': healthy ({healthy}); --force rebuilds it anyway")
    work = path / _WORK
    shutil.rmtree(work, ignore_errors=True)   # left by a reindex that was killed: scratch only
    work.mkdir()
    try:
        out = work / original.stem            # the Writer names its file after its directory
        try:
            salvage = _mcap_salvage(original) if storage_id == "mcap" else _sqlite_salvage(original, sidecars, work)
            messages, topics, start, duration = _rewrite(out, storage_id, salvage, path)
        except RecordingError:
            raise
        except Exception as exc:   # rosbags' parsers and writer raise many types for damaged input
            raise unreadable(original, exc) from None
        # the swap: originals out (renames, nothing copied), the rebuilt files in
        originals.mkdir()
        for p in [original, *sidecars, path / "metadata.yaml"]:
            if p.exists():
                p.rename(originals / p.name)
        (out / original.name).rename(original)
        (out / "metadata.yaml").rename(path / "metadata.yaml")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    done = {"-wal": "committed rows merged", "-journal": "uncommitted rows rolled back", "-shm": "rebuilt"}
    return Reindexed(path, storage_id, original.name, messages, topics, start, duration, originals,
                     [why for _, why in salvage.dropped], sum(n for n, _ in salvage.dropped),
                     [f"{p.name}: {done[p.name[len(original.name):]]}" for p in sidecars])


def _healthy(path: Path) -> str | None:
    """'metadata.yaml lists ...' when metadata.yaml opens with rosbags and agrees with the
    storage's own counts, else None.
    """
    from rosbags.rosbag2 import Reader

    if not (path / "metadata.yaml").is_file():
        return None
    try:
        with Reader(path) as reader:
            listed = {c.topic: c.msgcount for c in reader.connections}
            held: dict[str, int] = {}
            for storage in reader.storage.storages:
                for c in storage.connections:
                    held[c.topic] = held.get(c.topic, 0) + c.msgcount
            count = reader.message_count
    except Exception:   # rosbags raises many types for a damaged bag: not healthy
        return None
    if listed != {t: n for t, n in held.items() if t in listed or n}:
        return None
    return f"metadata.yaml lists the {count} messages its storage holds"


@dataclass
class _Salvage:
    """("connection", key, topic, msgtype, msgdef, rihs01, serialization format, QoS list) and
    ("message", key, log time ns, raw) items in file order; ``dropped`` (bytes, why) per chunk
    left out, filled as the items are read.
    """

    items: Iterator
    dropped: list = field(default_factory=list)


def _rewrite(out: Path, storage_id: str, salvage: _Salvage, bag: Path) -> tuple[int, int, int, int]:
    """Write the salvaged connections and messages as a new bag with the recorder's Writer;
    (messages, topics with messages, start ns, duration ns).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    from .recordings import _typestore

    writer = Writer(out, version=9, storage_plugin={"mcap": StoragePlugin.MCAP,
                                                    "sqlite3": StoragePlugin.SQLITE3}[storage_id])
    conns = {}
    with writer:
        for kind, key, *item in salvage.items:
            if kind == "connection":
                topic, msgtype, msgdef, rihs01, fmt, qos = item
                # a bag of an older schema has no definitions: the installed ones describe its types
                how = dict(msgdef=msgdef, rihs01=rihs01) if msgdef and rihs01 else dict(typestore=_typestore())
                conns[key] = writer.add_connection(topic, msgtype, serialization_format=fmt,
                                                   offered_qos_profiles=qos, **how)
            elif key in conns:   # a message of a channel never described cannot be read back
                writer.write(conns[key], *item)
        messages = sum(writer.counts.values())
        if not messages:
            raise RecordingError(f"recording '{bag}': no complete message to recover"
                                 + "".join(f"; dropped a {why}" for _, why in salvage.dropped))
    return (messages, sum(1 for n in writer.counts.values() if n), writer.min_timestamp,
            writer.max_timestamp - writer.min_timestamp)


def _rihs01(msgtype: str, msgdef: str, encoding: str) -> str:
    """The RIHS01 type hash of a message definition as stored (rosbags' parser and hash)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_idl(msgdef) if encoding == "ros2idl" else get_types_from_msg(msgdef, msgtype))
    return store.hash_rihs01(msgtype)


def _u(buf, at: int, n: int) -> int:
    return int.from_bytes(buf[at:at + n], "little")


def _string(buf, at: int) -> tuple[str, int]:
    """An MCAP string (uint32 length, UTF-8) at ``at``, and the offset after it."""
    n = _u(buf, at, 4)
    return bytes(buf[at + 4:at + 4 + n]).decode(), at + 4 + n


def _mcap_salvage(path: Path) -> _Salvage:
    """Every schema, channel and message of an MCAP file up to its end or its summary: the
    records of each complete chunk and those outside chunks. A chunk cut short by the end of
    the file, or whose data does not decompress or parse, is dropped and counted.
    """
    import mmap

    from rosbags.rosbag2.storage_mcap import decompress, get_qos

    try:
        with path.open("rb") as f:
            size = os.fstat(f.fileno()).st_size
            data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size >= len(_MAGIC) else b""
    except OSError as exc:
        raise RecordingError(f"recording '{path}': cannot be read ({exc.strerror or exc})") from None
    if not size:
        raise RecordingError(f"recording '{path}': empty (written to before its first flush): nothing to recover")
    if data[:len(_MAGIC)] != _MAGIC:
        raise RecordingError(f"recording '{path}': not an MCAP file (no MCAP magic)")
    salvage = _Salvage(iter(()))

    def records(buf, end: int, top: bool):
        """(offset, opcode, body) of each record in buf[:end]; at the top level a record that
        runs past the end stops the scan (counted as dropped when it is a chunk).
        """
        at = len(_MAGIC) if top else 0
        while at + 9 <= end:
            op, size = buf[at], _u(buf, at + 1, 8)
            if at + 9 + size > end:
                if not top:
                    raise ValueError(f"record at {at} runs past the chunk's end")
                if op == 0x06:
                    salvage.dropped.append((end - at, f"truncated chunk at byte {at} ({end - at} of {9 + size} bytes)"))
                return
            yield at, op, memoryview(buf)[at + 9:at + 9 + size]
            at += 9 + size
            if top and op == 0x0F:   # data end: the summary after it repeats what came before
                return

    schemas: dict[int, tuple[str, str, str]] = {}
    described: set[int] = set()

    def parse(op, body):
        if op == 0x03:     # schema: id, name, encoding, data
            name, at = _string(body, 2)
            encoding, at = _string(body, at)
            schemas[_u(body, 0, 2)] = (name, encoding, _string(body, at)[0])
        elif op == 0x04:   # channel: id, schema id, topic, message encoding, metadata map
            cid, sid = _u(body, 0, 2), _u(body, 2, 2)
            topic, at = _string(body, 4)
            fmt, at = _string(body, at)
            if cid not in described and sid in schemas:
                described.add(cid)
                name, encoding, text = schemas[sid]
                yield ("connection", cid, topic, name, text, _rihs01(name, text, encoding), fmt,
                       get_qos(bytes(body[at + 4:at + 4 + _u(body, at, 4)])))
        elif op == 0x05:   # message: channel id, sequence, log time, publish time, data
            yield "message", _u(body, 0, 2), _u(body, 6, 8), bytes(body[22:])

    def items():
        for at, op, body in records(data, len(data), top=True):
            if op != 0x06:
                yield from parse(op, body)
                continue
            try:   # chunk: start, end, uncompressed size, crc, compression, records
                compression, i = _string(body, 28)
                inner = decompress(bytes(body[i + 8:i + 8 + _u(body, i, 8)]), compression, _u(body, 16, 8),
                                   _u(body, 24, 4))
                parsed = [x for _, o, b in records(inner, len(inner), top=False) for x in parse(o, b)]
            except Exception as exc:   # decompressors and parsers raise many types
                first = (str(exc).splitlines() or [""])[0]
                salvage.dropped.append((9 + len(body), f"damaged chunk at byte {at} ({type(exc).__name__}: {first})"))
                continue
            yield from parsed

    salvage.items = items()
    return salvage


def _sqlite_salvage(original: Path, sidecars: list[Path], work: Path) -> _Salvage:
    """The committed rows of a SQLite3 bag: a copy (with its WAL or journal) opened by SQLite,
    which merges the WAL and rolls a hot journal back, then read by rosbags in insertion order.
    """
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    copy = work / "recovered.db3"
    for p in [original, *sidecars]:
        shutil.copy2(p, copy.with_name(copy.name + p.name[len(original.name):]))
    try:
        conn = sqlite3.connect(copy)
        try:
            check = conn.execute("PRAGMA quick_check").fetchone()[0]   # the first read recovers
            conn.execute("PRAGMA journal_mode=DELETE")                 # and the WAL goes into the file
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise RecordingError(f"recording '{original}': cannot be recovered ({type(exc).__name__}: {exc})") from None
    if check != "ok":
        raise RecordingError(f"recording '{original}': damaged SQLite3 file (quick_check: {check})")
    reader = Sqlite3Reader(copy)
    try:
        reader.open()
    except Exception as exc:   # rosbags raises many types for damaged storage files
        raise unreadable(original, exc) from None

    def items():
        try:
            for c in reader.connections:
                yield ("connection", c.id, c.topic, c.msgtype, c.msgdef.data, c.digest,
                       c.ext.serialization_format, c.ext.offered_qos_profiles)
            for row in reader.dbconn.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
                yield ("message", *row)
        finally:
            reader.close()

    return _Salvage(items())
