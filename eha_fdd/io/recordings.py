"""rosbag2 recordings of the interface contract, read and written with ``rosbags``.

Reading pairs the four required topics by ``header.stamp`` (never by arrival)
with the live detector's rule (``core.pairing``), dropping what it drops:
incomplete, non-finite, duplicated or late samples.
"""
from __future__ import annotations

import functools
import itertools
import json
import math
import mmap
import os
import sqlite3
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath

import numpy as np

from .. import contract
from ..core.pairing import StampPairer
from ..core.params import PlausibilityParams, ServiceParams
from . import cdr, sqlite_file
from .cdr import header_stamp_ns
from .progress import bar

# absolute topic -> (type, field) of the four inputs, in the contract's sample order
REQUIRED = {t.path: (t.msgtype, t.field) for t in contract.INPUTS}
# the Samples columns in that order
COLUMNS = ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")
LOAD_FORCE_TOPIC = contract.LOAD_FORCE.path
GROUND_TRUTH_FILE = "ground_truth.json"
ROS_DISTRO = "jazzy"   # of the typestore (Stores.ROS2_JAZZY), written into metadata.yaml


class RecordingError(ValueError):
    """A recording cannot be read or written; the message names the file or topic."""


STORAGE_IDS = {".mcap": "mcap", ".db3": "sqlite3"}   # storage file suffix -> rosbag2 storage id
# what SQLite keeps beside a database file: writes not yet in it (a WAL, a hot journal), and the WAL's index
SQLITE_WRITES = ("-wal", "-journal")
SQLITE_SIDECARS = (*SQLITE_WRITES, "-shm")


def storage_files(path: Path) -> list[Path]:
    """The rosbag2 storage files (MCAP, SQLite3) at the top of a directory."""
    return sorted(p for p in path.iterdir() if p.is_file() and p.suffix in STORAGE_IDS)


def check_bag_dir(path: str | Path) -> Path:
    """The path, if it is a rosbag2 directory; RecordingError naming it otherwise."""
    path = Path(path)
    if not path.is_dir():
        raise RecordingError(f"recording '{path}': no such directory")
    if not (path / "metadata.yaml").is_file():
        if stored := [p.name for p in storage_files(path)]:   # never closed: the recorder was killed
            raise RecordingError(f"recording '{path}': no metadata.yaml beside {', '.join(stored)} (a recording "
                                 f"that was not closed): `eha-fdd reindex {path}` can recover it")
        raise RecordingError(f"recording '{path}': no metadata.yaml (not a rosbag2 directory)")
    for db in (p for p in storage_files(path) if p.suffix == ".db3"):
        # storage is opened immutable (SQLite ignores these) and read page by page: refuse, never miss rows
        # (an empty WAL holds nothing; a journal at all is a transaction to roll back)
        side = next((s for suffix in SQLITE_WRITES if (s := db.with_name(db.name + suffix)).is_file()
                     and (suffix != "-wal" or s.stat().st_size)), None)
        if side is not None:
            raise RecordingError(f"recording '{path}': {side.name} beside {db.name} holds writes not in it (a "
                                 f"recording that was not closed): `eha-fdd reindex {path}` can merge them")
    return path


def unreadable(path: Path, exc: Exception) -> RecordingError:
    """The one-line error for a storage file rosbags cannot read (it raises many types)."""
    first = str(exc).splitlines()[0] if str(exc) else "corrupt"
    return RecordingError(f"recording '{path}': cannot be read ({type(exc).__name__}: {first})")


@functools.cache
def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


class _LazyTypestore:
    """The typestore, built (~0.3 s of CPU: hundreds of message classes) only when a message
    needs ``rosbags``' own decoding, which a regular recording never does.
    """

    def __getattr__(self, name):
        return getattr(_typestore(), name)


@dataclass
class Samples:
    """Complete input samples in processing order (SI)."""

    stamp_s: np.ndarray
    stamp_ns: np.ndarray
    torque_n_m: np.ndarray
    position_m: np.ndarray
    speed_rad_per_s: np.ndarray
    reference_m: np.ndarray
    dropped: int
    load_force_n: np.ndarray | None = None   # on the same stamps, NaN where absent


BATCH_MESSAGES = 40_000   # messages decoded and paired at a time (about 10 s of the inputs): bounded memory
# MCAP chunk bytes (uncompressed) decoded at a time: the Python paid per run is small beside its
# messages, and a run is still in the CPU's cache between its passes (indexes, headers, fields)
MCAP_RUN_BYTES = 4 << 20


def read_recording(path: str | Path, service: ServiceParams | None = None,
                   plausibility: PlausibilityParams | None = None) -> Samples:
    """Read and pair a contract recording; RecordingError (one line) if it cannot be.

    Parts are fed in log-time order through the same ``StampPairer`` rule as the live
    detector (``service``: its reorder window and pending limit), so a recording gives
    the samples the live node would have processed. The whole recording at once: the
    batches of ``stream_recording`` joined, with the load cell on the same stamps.
    """
    parts = list(_paired(path, service, plausibility, with_force=True))
    stamps = np.concatenate([p[0] for p in parts])
    s = _samples(stamps, np.concatenate([p[1] for p in parts]), parts[-1][2])
    fs, fv = np.concatenate([p[3] for p in parts]), np.concatenate([p[4] for p in parts])
    if len(fs):
        first_stamps, first = np.unique(fs, return_index=True)      # the first force of each stamp
        k = np.minimum(np.searchsorted(first_stamps, stamps), len(first_stamps) - 1)
        s.load_force_n = np.where(first_stamps[k] == stamps, fv[first[k]], math.nan)
    return s


def stream_recording(path: str | Path, service: ServiceParams | None = None,
                     plausibility: PlausibilityParams | None = None) -> Iterator[Samples]:
    """``read_recording`` in consecutive batches of samples (about ``BATCH_MESSAGES`` messages
    each, so memory does not grow with the recording); ``dropped`` counts the drops so far, the
    last batch (possibly empty) the total. No load cell. Errors as ``read_recording``'s, raised
    when reached.
    """
    for stamps, values, dropped, _, _ in _paired(path, service, plausibility, with_force=False):
        yield _samples(stamps, values, dropped)


def _samples(stamps: np.ndarray, values: np.ndarray, dropped: int) -> Samples:
    values = values.reshape(-1, len(REQUIRED))
    return Samples(stamp_s=stamps / 1e9, stamp_ns=stamps, dropped=dropped,
                   **{name: values[:, i] for i, name in enumerate(COLUMNS)})


class _Sqlite3Storage:
    """rosbags' storage-reader interface for one SQLite3 file, without the full scans of the
    messages table that rosbags' ``Sqlite3Reader`` makes on opening (per-topic counts, time
    range: 2-4 s of CPU for 10 minutes at 1 kHz) for figures metadata.yaml states and replay
    never uses. Its connections are the topics table's; ``_LightReader`` gives them the
    recording's QoS and format, so ``Reader.messages`` matches them as it matches rosbags' own.
    """

    def __init__(self, path):
        self.path, self.connections, self.db = path, [], None
        self.fd = None   # a descriptor of the file SQLite reads where ``path`` is not it (``_decompressed``)

    def open(self) -> None:  # noqa: A003 (the name rosbags' storage interface calls)
        from rosbags.interfaces import Connection, MessageDefinition, MessageDefinitionFormat

        self.db = sqlite3.connect(f"file:{urllib.parse.quote(str(self.path))}?mode=ro&immutable=1", uri=True)
        # pages read in place, not copied into SQLite's page cache: ~0.4 s of CPU per 10 minutes of a
        # seven-topic 1 kHz recording; SQLite caps the mapping at its compile-time limit (2 GiB) and
        # reads the rest as before. The file is opened read-only and immutable: nothing is written to it
        self.db.execute("PRAGMA mmap_size = 1099511627776")
        none = MessageDefinition(MessageDefinitionFormat.NONE, "")
        self.connections = [Connection(id=i, topic=name, msgtype=msgtype, msgdef=none, digest="", msgcount=0,
                                       ext=None, owner=self)
                            for i, name, msgtype in self.db.execute("SELECT id, name, type FROM topics")]

    def close(self) -> None:
        self.db.close()
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def message_pages(self) -> sqlite_file.MessagePages | None:
        """The messages read from the file's pages (``sqlite_file``), or None where SQLite must read them."""
        roots = sqlite_file.roots(self.db)
        if roots is None:
            return None
        fd = self.fd if self.fd is not None else os.open(self.path, os.O_RDONLY)
        try:
            if not os.fstat(fd).st_size:
                return None
            mapped = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)   # outlives the descriptor, and the arrays made of it
        finally:
            if fd != self.fd:
                os.close(fd)
        try:
            return sqlite_file.MessagePages(np.frombuffer(mapped, dtype=np.uint8), *roots)
        except sqlite_file.Unread:
            return None

    def messages(self, connections, start=None, stop=None):
        """(connection, log time, bytes) of ``connections`` by log time (for message-compressed bags)."""
        by_id = {c.id: c for c in connections}
        if not by_id:
            return
        rows = self.db.execute(f"SELECT topic_id, timestamp, data FROM messages WHERE {_topic_filter(sorted(by_id))} "
                               "AND timestamp >= ? AND timestamp < ? ORDER BY timestamp, id",
                               (start or 0, stop or 2**63 - 1))
        while batch := rows.fetchmany(BATCH_MESSAGES):
            for cid, log_ns, data in batch:
                yield by_id[cid], log_ns, data


ZSTD_READ_BYTES, ZSTD_OUT_BYTES = 1 << 16, 1 << 17   # per step: blocks the allocator reuses, not maps anew


def _file_compressed_sqlite3(path: Path) -> tuple[dict, list[Path]] | None:
    """(metadata, storage files) of a recording of SQLite3 files zstd-compressed whole (rosbag2's
    'file' mode), or None for any other -- and for metadata rosbags must judge (it says what is wrong).
    """
    import yaml

    try:
        meta = yaml.safe_load((path / "metadata.yaml").read_text())
        info = meta["rosbag2_bagfile_information"]
        files = [path / PurePath(x).name for x in info["relative_file_paths"]]
        if (info["storage_identifier"] == "sqlite3" and str(info.get("compression_mode") or "").lower() == "file"
                and info.get("compression_format") == "zstd" and all(f.is_file() for f in files)):
            return meta, files
    except Exception:  # noqa: BLE001 (any fault in the metadata: rosbags' open reports it)
        pass
    return None


def _decompressed(src: Path, dst: Path) -> int:
    """A read-write descriptor of ``dst``, created to hold the zstd file ``src`` decompressed, its
    frames one after another as rosbags reads them. A truncated file raises EOFError, a corrupt
    one ZstdError (rosbags' zstd binding).
    """
    from rosbags.rosbag2.reader import zstd   # rosbags' own binding: compression.zstd or backports.zstd

    fd = os.open(dst, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with open(src, "rb") as f:
            d = zstd.ZstdDecompressor()
            while True:
                if d.eof:
                    data = d.unused_data or f.read(ZSTD_READ_BYTES)
                    if not data:
                        return fd
                    d = zstd.ZstdDecompressor()
                elif d.needs_input:
                    data = f.read(ZSTD_READ_BYTES)
                    if not data:
                        raise EOFError(f"'{src.name}' ends within a zstd frame (truncated)")
                else:
                    data = b""
                out = memoryview(d.decompress(data, ZSTD_OUT_BYTES))
                while out:
                    out = out[os.write(fd, out):]
    except BaseException:
        os.close(fd)
        raise


def _light_reader(path):
    """The rosbags ``Reader`` of a recording, its SQLite3 files opened by ``_Sqlite3Storage``."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.reader import DirectoryReader

    class Directory(DirectoryReader):
        STORAGE_PLUGINS = {**DirectoryReader.STORAGE_PLUGINS, "sqlite3": _Sqlite3Storage}

        def open(self) -> None:  # noqa: A003 (rosbags' Reader interface)
            compressed = _file_compressed_sqlite3(self.path)
            if compressed is None:
                super().open()
            else:
                self._open_decompressed(*compressed)
            ext = {(c.topic, c.msgtype): c.ext for c in self.connections}
            for storage in self.storages:
                if isinstance(storage, _Sqlite3Storage):
                    storage.connections = [x._replace(ext=ext.get((x.topic, x.msgtype))) for x in storage.connections]

        def _open_decompressed(self, meta: dict, files: list[Path]) -> None:
            """Open a view of the recording as rosbags does: its metadata saying uncompressed, its
            storage files decompressed (``_decompressed``) -- where rosbags would decompress them
            itself, ~0.1 s of CPU more per 10 minutes of a seven-topic 1 kHz recording (reads and
            writes of 64 KiB through Python file objects). The view is removed once SQLite holds its
            files open; the reader and its storages name the recording's own files.
            """
            import tempfile

            fds: list[int] = []
            try:
                with tempfile.TemporaryDirectory(prefix="eha_fdd-") as view:
                    for f in files:
                        fds.append(_decompressed(f, Path(view, f.stem)))
                    info = meta["rosbag2_bagfile_information"]
                    info.update(compression_mode="", compression_format="", relative_file_paths=[f.stem for f in files])
                    Path(view, "metadata.yaml").write_text(json.dumps(meta))   # (JSON is YAML)
                    real, self.path = self.path, Path(view)
                    try:
                        super().open()
                    finally:
                        self.path = real
            except BaseException:
                for fd in fds:
                    os.close(fd)
                raise
            self.metadata = self.metadata._replace(compression_mode="file", compression_format="zstd")
            for storage, f, fd in zip(self.storages, files, fds):
                storage.path, storage.fd = f, fd

    class LightReader(Reader):
        STORAGE_PLUGINS = {**Reader.STORAGE_PLUGINS, "dir": Directory}

    return LightReader(path)


def _paired(path, service, plausibility, with_force):
    """(stamps, values (k, 4), dropped so far, load-force stamps, load forces) per batch of messages."""
    path = check_bag_dir(path)
    svc = service or ServiceParams()
    pairer = StampPairer(len(REQUIRED), int(round(svc.reorder_window_s * 1e9)), svc.pending_limit,
                         (plausibility or PlausibilityParams()).bounds(contract.INPUT_PARTS),
                         int(round(svc.max_gap_s * 1e9)))
    store = _LazyTypestore()
    no_force = np.zeros(0, dtype=np.int64), np.zeros(0)
    try:
        with _light_reader(path) as reader:
            by_topic = {c.topic: c for c in reader.connections}
            # a wrong type first, as replay --publish reports it, then what is missing
            for topic, (msgtype, _) in REQUIRED.items():
                conn = by_topic.get(topic)
                if conn is not None and conn.msgtype != msgtype:
                    raise RecordingError(f"recording '{path}': topic '{topic}' has type {conn.msgtype}, "
                                         f"expected {msgtype}")
            for topic in REQUIRED:
                if topic not in by_topic:
                    raise RecordingError(f"recording '{path}': required topic '{topic}' missing")
            fields = {by_topic[t].id: (msgtype, field) for t, (msgtype, field) in REQUIRED.items()}
            fconn = by_topic.get(LOAD_FORCE_TOPIC)
            if with_force and fconn is not None and fconn.msgtype == contract.LOAD_FORCE.msgtype:
                fields[fconn.id] = (fconn.msgtype, contract.LOAD_FORCE.field)
            wanted = [c for c in reader.connections if c.id in fields]
            counts = np.zeros(max(fields) + 1, dtype=np.int64)   # messages read, by connection id
            part = np.full(max(fields) + 1, -1)        # connection id -> index of the input it carries
            for i, t in enumerate(REQUIRED):
                part[by_topic[t].id] = i
            shown = bar(total=sum(c.msgcount for c in wanted), desc=f"read {path.name}", unit="msg")
            for cids, stamps, values in _coalesced(_decoded_batches(reader, wanted, fields, store)):
                shown.update(len(cids))
                counts += np.bincount(cids, minlength=len(counts))
                index = part[cids]
                is_part = index >= 0
                released = pairer.add_many(stamps[is_part], index[is_part], values[is_part])
                force = (stamps[~is_part], values[~is_part]) if with_force else no_force
                yield (*released, pairer.dropped, *force)
            for c in wanted:  # a damaged chunk can end the iteration early without an error
                if counts[c.id] != c.msgcount:
                    raise RecordingError(f"recording '{path}': topic '{c.topic}' has {counts[c.id]} readable "
                                         f"messages of {c.msgcount} listed in metadata.yaml (corrupt storage)")
    except RecordingError:
        raise
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise unreadable(path, exc) from None
    rows = pairer.finish()
    yield (np.array([r[0] for r in rows], dtype=np.int64),
           np.array([r[1] for r in rows], dtype=float).reshape(len(rows), len(REQUIRED)), pairer.dropped, *no_force)


def _coalesced(batches):
    """Consecutive decoded batches joined into batches of at least ``BATCH_MESSAGES`` messages: what
    is paid per batch (pairing, the detector's vectorised run) is then paid per ~10 s of inputs,
    not per MCAP chunk (a 768 KiB chunk of a seven-topic rig recording holds ~1 000 input messages).
    """
    pending, n = [], 0
    for batch in batches:
        pending.append(batch)
        n += len(batch[0])
        if n >= BATCH_MESSAGES:
            yield _joined(pending)
            pending, n = [], 0
    if pending:
        yield _joined(pending)


def _joined(batches):
    return batches[0] if len(batches) == 1 else tuple(np.concatenate([b[k] for b in batches]) for k in range(3))


def _decoded_batches(reader, wanted, fields, store):
    """(connection ids, stamps, values) of the messages in log order, per batch, in the order
    ``reader.messages`` yields them. MCAP chunks are read straight from their message
    indexes, SQLite3 rows in bulk through the standard library's sqlite3; message-compressed
    bags, and any chunk whose index does not match its data, through ``rosbags``.
    """
    from rosbags.rosbag2.storage_mcap import McapReader

    top = reader.storage
    if top.metadata.compression_mode == "message":
        yield from _list_batches(((c.id, raw) for c, _, raw in reader.messages(connections=wanted)), fields, store)
        return
    for storage in top.storages:
        own = {x.id: c for x in storage.connections for c in wanted if (x.topic, x.msgtype) == (c.topic, c.msgtype)}
        if not own:
            continue
        if isinstance(storage, McapReader):
            yield from _mcap_batches(storage, own, fields, store)
        elif isinstance(storage, _Sqlite3Storage):
            yield from _sqlite_batches(storage, own, fields, store)
        else:
            raise RecordingError(f"storage '{storage.path}': not MCAP or SQLite3")


def _list_batches(messages, fields, store):
    """Batches of (connection id, raw bytes) pairs, decoded."""
    while batch := list(itertools.islice(messages, BATCH_MESSAGES)):
        cids, raws = zip(*batch)
        yield _decode_batch(np.array(cids, dtype=np.int64), raws, fields, store)


def _decode_batch(cids: np.ndarray, raws, fields, store):
    """Messages (raw bytes, in log order) of the connections ``cids``, decoded per connection."""
    buf, starts, lengths = cdr.joined(raws)
    return _decoded_at(buf, cids, starts, lengths, fields, store)


def _to_reader(own) -> np.ndarray:
    """Storage connection id -> the reader's connection id, from ``own`` ({storage id: reader connection})."""
    to_reader = np.zeros(max(own) + 1, dtype=np.int64)
    for x, c in own.items():
        to_reader[x] = c.id
    return to_reader


def _sqlite_batches(storage, own, fields, store):
    """The rows rosbags' ``Sqlite3Reader.messages`` yields (by log time, ties in row order: the
    timestamp index's own order), about ``BATCH_MESSAGES`` at a time: read from the file's pages
    (``sqlite_file``: ~2 s of CPU less per 10 minutes of a seven-topic 1 kHz recording than SQLite's
    index walk), and through SQLite (``_sqlite_queried``) from where the pages are not as rosbag2
    writes them, if anywhere.
    """
    to_reader = _to_reader(own)
    wanted = max(sum(c.msgcount for c in own.values()), 1)      # metadata.yaml's counts
    pages, after = storage.message_pages(), None
    if pages is not None:
        read = np.zeros(max(own) + 1, dtype=bool)
        read[list(own)] = True
        try:
            for topics, starts, lengths in pages.batches(read, BATCH_MESSAGES * int(pages.item_cells.sum()) // wanted
                                                         + 1):
                if len(topics):
                    yield _decoded_at(pages.bytes, to_reader[topics], starts, lengths, fields, store)
            return
        except sqlite_file.Unread as e:
            after = e.after
    yield from _sqlite_queried(storage, own, to_reader, wanted, fields, store, after)


def _sqlite_queried(storage, own, to_reader, wanted, fields, store, after):
    """``_sqlite_batches`` through SQLite, after the index key ``after`` ((log time, row id), or from
    the start if None), in batches of log time holding about ``BATCH_MESSAGES`` rows. Each batch is
    one row of SQLite aggregates -- the topic ids and byte lengths as text, the messages' bytes
    concatenated (the aggregates take the ordered subquery's rows in its order) -- since a Python
    tuple per message cost as much as the reading itself.
    """
    first, last = storage.db.execute("SELECT min(timestamp), max(timestamp) FROM messages").fetchone()
    if first is None:
        return
    after_time, after_id = after or (first - 1, 0)
    span = (last - first + 1) * BATCH_MESSAGES // wanted + 1
    query = ("SELECT CAST(group_concat(topic_id) AS BLOB), CAST(group_concat(length(data)) AS BLOB), "
             "CAST(group_concat(data, '') AS BLOB) FROM (SELECT topic_id, data FROM messages WHERE "
             f"{_topic_filter(sorted(own))} AND timestamp >= ? AND timestamp < ? AND (timestamp > ? OR id > ?) "
             "ORDER BY timestamp, id)")
    for start in range(max(first, after_time), last + 1, span):
        topics, lengths, data = storage.db.execute(query, (start, start + span, after_time, after_id)).fetchone()
        if topics is None:
            continue
        cids = to_reader[np.fromstring(topics, dtype=np.int64, sep=",")]
        lengths = np.fromstring(lengths, dtype=np.int64, sep=",")
        starts = np.cumsum(lengths) - lengths
        if len(cids) != len(lengths) or starts[-1] + lengths[-1] != len(data):
            raise RecordingError(f"storage '{storage.path}': messages table not read whole")
        yield _decoded_at(cdr.Buffer(np.frombuffer(data, dtype=np.uint8)), cids, starts, lengths, fields, store)


def _decoded_at(buf, cids, starts, sizes, fields, store):
    """(``cids``, stamps, values) of the messages at ``starts`` (``sizes`` bytes each) of ``buf``
    (a ``cdr.Buffer``), in their order, of the connections ``cids`` (all of ``fields``).
    """
    stamps, values = np.empty(len(cids), dtype=np.int64), np.empty(len(cids))
    for cid, (msgtype, field) in fields.items():
        at = cids == cid
        if at.any():
            stamps[at], values[at] = cdr.decode_sized(buf, starts[at], sizes[at], msgtype, field, store)
    return cids, stamps, values


def _topic_filter(ids: list[int]) -> str:
    """SQL keeping the rows of the topic ``ids`` (sorted): a range when they are consecutive, as a
    recorder numbers the topics it subscribes to -- an IN list costs ~0.2 s more per 10 minutes of
    a seven-topic 1 kHz recording, evaluated on every row the timestamp index walks.
    """
    if ids[-1] - ids[0] + 1 == len(ids):
        return f"topic_id BETWEEN {ids[0]} AND {ids[-1]}"
    return f"topic_id IN ({','.join(map(str, ids))})"


def _mcap_batches(storage, own, fields, store):
    """Batches of the messages of ``own`` channels in rosbags' order (by log time, ties in file
    order), each a run of MCAP chunks of about ``MCAP_RUN_BYTES``: what is paid per batch in
    Python is then paid per few chunks, not per chunk (rosbag2's 768 KiB chunk of a seven-topic
    rig recording holds ~1 000 input messages).
    """
    chunks = sorted((c for c in storage.chunks if any(c.channel_count.get(cid, 0) for cid in own)),
                    key=lambda c: c.chunk_start_offset)
    if any(a.message_end_time > b.message_start_time for a, b in zip(chunks, chunks[1:])):
        # chunks overlap in time: rosbags merges them message by message
        yield from _list_batches(((own[c.id].id, raw) for c, _, raw in storage.messages(
            [x for x in storage.connections if x.id in own])), fields, store)
        return
    if not chunks:
        return
    with open(storage.path, "rb") as f:   # the map outlives the file object, and the arrays made of it
        file = cdr.Buffer(np.frombuffer(mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ), dtype=np.uint8))
    run, n = [], 0
    for chunk in chunks:
        run.append(chunk)
        n += chunk.uncompressed_size
        if n >= MCAP_RUN_BYTES or chunk is chunks[-1]:
            yield from _chunks_read(storage, file, run, own, fields, store)
            run, n = [], 0


def _chunks_read(storage, file, chunks, own, fields, store):
    """A run of chunks as one batch (``_chunk_batch``) or, where an index does not describe its
    chunk's data, chunk by chunk, rosbags scanning the chunk that disagrees.
    """
    from rosbags.rosbag2.storage_mcap import msgsrc

    batch = _chunk_batch(file, chunks, own, fields, store)
    if batch is not None:
        yield batch
    elif len(chunks) > 1:
        for chunk in chunks:
            yield from _chunks_read(storage, file, [chunk], own, fields, store)
    else:
        (chunk,) = chunks
        msgs = msgsrc(chunk, own, chunk.message_start_time, chunk.message_end_time + 1, storage.bio)
        yield from _list_batches(((m.connection.id, m.data) for m in msgs if m.connection), fields, store)


def _chunk_batch(file, chunks, own, fields, store):
    """The messages of ``own`` channels in a run of ``chunks`` of the mapped MCAP ``file`` (a
    ``cdr.Buffer``), found from the chunks' message indexes and decoded where they lie (in the
    file itself when the chunks are stored uncompressed), or None where an index does not
    describe its chunk's data (opcode, channel, log time, bounds).
    """
    from rosbags.rosbag2.storage_mcap import decompress

    # each chunk record: opcode, length (9 bytes), start and end time, uncompressed size (24), crc (4),
    # compression (4 + its length), compressed size (8), then the records
    data_at = [c.chunk_start_offset + 9 + 40 + len(c.compression) for c in chunks]
    crcs = [int.from_bytes(file.u8[c.chunk_start_offset + 9 + 24:c.chunk_start_offset + 9 + 28], "little")
            for c in chunks]
    data = [decompress(file.u8[at:at + c.compressed_size], c.compression, c.uncompressed_size, crc)
            for c, at, crc in zip(chunks, data_at, crcs)]
    if any(c.compression for c in chunks):
        buf, base, _ = cdr.joined(data)
    else:
        buf, base = file, np.array(data_at)
    # message indexes (opcode 7, length, channel id (2), bytes of (log time, offset) pairs (4), the pairs)
    listed = [(j, cid, c.message_index_offsets.get(cid)) for j, c in enumerate(chunks) for cid in own
              if c.channel_count.get(cid, 0)]
    if any(at is None for _, _, at in listed):
        return None
    j, cid, at = (np.array(x, dtype=np.int64) for x in zip(*listed))
    if at.max() + 15 > len(file.u8):
        return None
    size = file.views[4][at + 11].astype(np.int64)
    if (np.any(file.u8[at] != 0x07) or np.any(file.views[2][at + 9] != cid) or np.any(size == 0)
            or np.any(size % 16) or np.any(at + 15 + size > len(file.u8))):
        return None
    count = size // 16
    pair = np.repeat(at + 15 - 16 * (np.cumsum(count) - count), count) + 16 * np.arange(int(count.sum()))
    times, offsets = (file.views[8][pair + k].astype(np.int64) for k in (0, 8))
    chunk, channel = np.repeat(j, count), np.repeat(cid, count)
    # each message record: opcode 5, length (8), channel id (2), sequence (4), log and publish time (16), data
    end = np.array([c.uncompressed_size for c in chunks])[chunk]
    if offsets.min() < 0 or np.any(offsets + 31 > end):
        return None
    # by chunk, then log time, ties in file order; the headers gathered in that order, which is the
    # file's in a recording written as messages arrive: memory read forwards, not channel by channel
    order = np.lexsort((offsets, times, chunk))
    at, times, chunk, channel, end = (x[order] for x in (base[chunk] + offsets, times, chunk, channel, end))
    head = cdr.rows_at(buf.u8, at, 31)
    length = cdr.column(head, 1, "<u8").astype(np.int64)
    if (np.any(head[:, 0] != 0x05) or np.any(length < 22) or np.any(at - base[chunk] + 9 + length > end)
            or np.any(cdr.column(head, 9, "<u2") != channel)
            or np.any(cdr.column(head, 15, "<u8").astype(np.int64) != times)
            or np.any(times < np.array([c.message_start_time for c in chunks])[chunk])
            or np.any(times > np.array([c.message_end_time for c in chunks])[chunk])):
        return None
    return _decoded_at(buf, _to_reader(own)[channel], at + 31, length - 22, fields, store)


def write_recording(path: str | Path, signals: dict[str, np.ndarray], storage: str = "mcap",
                    ground_truth: dict | None = None, with_optional: bool = True, compress: bool = False) -> Path:
    """Write bench ``signals`` (``bench.simulate.SIGNALS``) as a contract recording.

    Refuses to touch an existing path. ``ground_truth`` is stored beside the
    storage file as ``ground_truth.json`` (rosbag2 readers ignore extra files). ``compress``: zstd
    as rosbag2 does it, inside the MCAP file's chunks (Foxglove and the mcap tools read them), or
    the whole SQLite3 file (its storage compresses nothing itself).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    from ..bench.simulate import OPTIONAL_SIGNALS, REQUIRED_SIGNALS

    path = Path(path)
    if path.exists():
        raise RecordingError(f"recording '{path}': already exists, not overwritten")
    if not path.parent.is_dir():
        raise RecordingError(f"recording '{path}': parent directory does not exist")
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}.get(storage)
    if plugin is None:
        raise RecordingError(f"recording '{path}': unknown storage '{storage}' (mcap or sqlite3)")
    store = _typestore()
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    JointState = T["sensor_msgs/msg/JointState"]
    Wrench, WrenchStamped, Vector3 = (T["geometry_msgs/msg/Wrench"], T["geometry_msgs/msg/WrenchStamped"],
                                      T["geometry_msgs/msg/Vector3"])
    FluidPressure = T["sensor_msgs/msg/FluidPressure"]
    empty = np.zeros(0)

    def joint(header, field, value):
        arrays = dict(position=empty, velocity=empty, effort=empty)
        arrays[field] = np.array([value])
        return JointState(header=header, name=["eha"], **arrays)

    topics = list(REQUIRED_SIGNALS.items()) + (list(OPTIONAL_SIGNALS.items()) if with_optional else [])
    writer = Writer(path, version=9, storage_plugin=plugin)
    if compress:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode
        writer.set_compression(CompressionMode.STORAGE if plugin == StoragePlugin.MCAP else CompressionMode.FILE,
                               CompressionFormat.ZSTD)
    with writer:
        conns = {t: writer.add_connection(t.path, t.msgtype, typestore=store) for t, _ in topics}
        force = writer.add_connection(LOAD_FORCE_TOPIC, contract.LOAD_FORCE.msgtype, typestore=store)
        cols = {k: np.asarray(v).tolist() for k, v in signals.items()}
        for k, t in enumerate(cols["t"]):
            ns = int(round(t * 1e9))
            header = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="eha")
            for topic, key in topics:
                msg = (joint(header, topic.field, cols[key][k]) if topic.msgtype == JointState.__msgtype__ else
                       FluidPressure(header=header, fluid_pressure=cols[key][k], variance=0.0))
                writer.write(conns[topic], ns, store.serialize_cdr(msg, msg.__msgtype__))
            msg = WrenchStamped(header=header, wrench=Wrench(force=Vector3(x=cols["load_force_n"][k], y=0.0, z=0.0),
                                                             torque=Vector3(x=0.0, y=0.0, z=0.0)))
            writer.write(force, ns, store.serialize_cdr(msg, msg.__msgtype__))
    meta = path / "metadata.yaml"   # rosbags names itself; the messages are Jazzy's (type hashes)
    meta.write_text(meta.read_text().replace("ros_distro: rosbags", f"ros_distro: {ROS_DISTRO}"))
    if ground_truth is not None:
        (path / GROUND_TRUTH_FILE).write_text(json.dumps(ground_truth, indent=2) + "\n")
    return path


def read_ground_truth(path: str | Path) -> dict | None:
    f = Path(path) / GROUND_TRUTH_FILE
    return json.loads(f.read_text()) if f.is_file() else None


def recorded_lock(path: str | Path) -> str | None:
    """What a recording says of a lock of its rod, where it says one: its ``ground_truth.json``
    (``eha-fdd simulate``) jammed, or a true ``/bench/locked`` (the bench's ground truth, as
    ``eha-fdd record`` takes it live). None where it says nothing, or that the rod was free.
    """
    from rosbags.rosbag2 import Reader

    truth = read_ground_truth(path)
    if truth and truth.get("jammed"):
        return f"its {GROUND_TRUTH_FILE} says the rod was locked from stamp {truth.get('jam_stamp')} s"
    path = check_bag_dir(path)
    store = _typestore()
    try:
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic == contract.LOCKED.path and c.msgtype == contract.BOOL]
            if not conns:   # (no connections given: rosbags reads them all)
                return None
            for conn, log_ns, raw in reader.messages(connections=conns):
                if store.deserialize_cdr(raw, conn.msgtype).data:
                    return f"its {contract.LOCKED.path} says the rod was locked from log time {log_ns / 1e9:.3f} s"
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise unreadable(path, exc) from None
    return None


def check_samples(path: str | Path, samples: Samples, sample_time_s: float) -> None:
    """Refuse what the fixed-step observers cannot process: no complete sample at all, or samples
    at another rate (they are discretised for ``sample_time_s``; resampling would invent data).
    """
    topics = ", ".join(REQUIRED)
    if len(samples.stamp_ns) == 0:
        raise RecordingError(f"recording '{path}': no complete input sample on {topics}")
    if len(samples.stamp_ns) > 1:
        step_s = float(np.median(np.diff(samples.stamp_ns))) / 1e9
        if abs(step_s - sample_time_s) > 0.1 * sample_time_s:
            raise RecordingError(
                f"recording '{path}': topic '{next(iter(REQUIRED))}' (and the other inputs) sampled at "
                f"{1 / step_s:.4g} Hz, the observers run at {1 / sample_time_s:.4g} Hz "
                f"(detection.sample_time_s {sample_time_s:g} s): resample the recording first")


PRESSURE_TOPICS = tuple(t.path for t in contract.PRESSURES)


def has_pressures(path: str | Path) -> bool:
    """Whether a recording lists an EHA chamber-pressure topic (from its metadata, cheap)."""
    from rosbags.rosbag2 import Reader

    path = check_bag_dir(path)
    try:
        with Reader(path) as reader:
            return any(c.topic in PRESSURE_TOPICS for c in reader.connections)
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise unreadable(path, exc) from None


def read_pressures(path: str | Path, stamp_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The EHA chamber pressures of a recording on the samples' stamps ``stamp_ns`` (NaN where a
    sample has none), or None when the recording holds neither pressure topic.

    Joined by exact stamp: the live detector's ``pairing.OptionalJoin`` gives the same whenever
    a pressure arrives within the reorder window of its sample, which a recording replays.
    """
    from rosbags.rosbag2 import Reader

    path = check_bag_dir(path)
    store = _typestore()
    found: list[dict[int, float]] = [{}, {}]   # memory grows with the recording: replay reads it whole
    try:
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic in PRESSURE_TOPICS]
            if not conns:
                return None
            for c in conns:
                if c.msgtype != "sensor_msgs/msg/FluidPressure":
                    raise RecordingError(f"recording '{path}': topic '{c.topic}' has type {c.msgtype}, "
                                         "expected sensor_msgs/msg/FluidPressure")
            for conn, _log_ns, raw in reader.messages(connections=conns):
                msg = store.deserialize_cdr(raw, conn.msgtype)
                found[PRESSURE_TOPICS.index(conn.topic)].setdefault(header_stamp_ns(msg.header),
                                                                    float(msg.fluid_pressure))
    except RecordingError:
        raise
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise unreadable(path, exc) from None
    stamps = np.asarray(stamp_ns, dtype=np.int64).tolist()
    return tuple(np.array([f.get(s, math.nan) for s in stamps]) for f in found)
