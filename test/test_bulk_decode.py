"""The bulk paths equal the one-by-one reference: CDR decoding (``eha_fdd.io.cdr``) equals ``rosbags``
``deserialize_cdr`` on every message, and ``StampPairer.add_many`` equals ``add`` part by part.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from eha_fdd.io import cdr
from eha_fdd.core.pairing import StampPairer
from eha_fdd.io.recordings import LOAD_FORCE_TOPIC, REQUIRED

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
BAGS = sorted(p for p in (Path(__file__).resolve().parent.parent / "bags").iterdir() if p.is_dir())


def reference(raws, msgtype, field):
    pairs = [cdr.decode_one(r, msgtype, field, STORE) for r in raws]
    return np.array([p[0] for p in pairs], dtype=np.int64), np.array([p[1] for p in pairs])


def assert_same(raws, msgtype, field):
    stamps, values = cdr.decode_many(raws, msgtype, field, STORE)
    ref_stamps, ref_values = reference(raws, msgtype, field)
    np.testing.assert_array_equal(stamps, ref_stamps)
    # bit for bit, NaN payloads included
    np.testing.assert_array_equal(values.view(np.int64), ref_values.view(np.int64))


@pytest.mark.parametrize("bag", BAGS, ids=[b.name for b in BAGS])
def test_every_message_of_the_reference_bags(bag):
    with Reader(bag) as reader:
        for conn in reader.connections:
            field = REQUIRED[conn.topic][1] if conn.topic in REQUIRED else "wrench.force.x"
            assert conn.topic in REQUIRED or conn.topic == LOAD_FORCE_TOPIC
            raws = [raw for _, _, raw in reader.messages(connections=[conn])]
            assert len(raws) == conn.msgcount > 0
            assert_same(raws, conn.msgtype, field)


def header(ns, frame="eha"):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=frame)


def joint(ns, frame="eha", names=("eha",), **arrays):
    full = {k: np.array(arrays.get(k, []), dtype=float) for k in ("position", "velocity", "effort")}
    return bytes(STORE.serialize_cdr(T["sensor_msgs/msg/JointState"](header=header(ns, frame), name=list(names),
                                                                     **full), "sensor_msgs/msg/JointState"))


def test_odd_joint_states():
    rng = np.random.default_rng(3)
    raws = []
    for k in range(400):
        ns = 17 * 10**9 + k * 10**6 - (k % 7) * 3 * 10**9        # some stamps before 0 s: negative sec
        frame = ["eha", "", "a", "ab", "abcd", "frame_with_a_long_name"][k % 6]
        names = [(), ("eha",), ("a", "bc"), ("x" * (k % 5),)][k % 4]
        n = [1, 1, 1, 0, 2, 3][k % 6]
        arrays = {f: rng.normal(size=n) * 10.0 ** rng.integers(-8, 8) for f in ("position", "velocity", "effort")
                  if rng.random() < 0.8}
        if k % 11 == 0 and "position" in arrays and n:
            arrays["position"][0] = [math.nan, math.inf, -math.inf, -0.0][k % 4]
        raws.append(joint(ns, frame, names, **arrays))
    raws.append(joint(5, "é", position=[1.5]))                   # non-ASCII frame: rosbags decides
    raws.append(joint(6, position=[2.5])[:2] + b"\x00\x00" + joint(6, position=[2.5])[4:])  # options bytes
    for field in ("position", "velocity", "effort"):
        assert_same(raws, "sensor_msgs/msg/JointState", field)


def test_big_endian_falls_back():
    le = joint(17 * 10**9 + 5, position=[0.25])
    msg = STORE.deserialize_cdr(le, "sensor_msgs/msg/JointState")
    be = bytes(STORE.serialize_cdr(msg, "sensor_msgs/msg/JointState", little_endian=False))
    assert be[:2] == b"\x00\x00"
    assert_same([be, le, be], "sensor_msgs/msg/JointState", "position")


def test_wrench_and_pressure():
    wr, fp = "geometry_msgs/msg/WrenchStamped", "sensor_msgs/msg/FluidPressure"
    V = T["geometry_msgs/msg/Vector3"]
    W = T["geometry_msgs/msg/Wrench"]
    wrenches = [STORE.serialize_cdr(T[wr](header=header(10**9 * k + k, "f" * (k % 4)), wrench=W(
        force=V(x=k * 0.5 - 3, y=1.0, z=2.0), torque=V(x=0.0, y=0.0, z=float("nan")))), wr) for k in range(50)]
    assert_same(wrenches, wr, "wrench.force.x")
    pressures = [STORE.serialize_cdr(T[fp](header=header(k, "p" * (k % 3)), fluid_pressure=1e5 + k, variance=0.0), fp)
                 for k in range(50)]
    assert_same(pressures, fp, "fluid_pressure")


def test_header_frame_id_of_every_stamped_type_either_endianness():
    V, W = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Wrench"]
    wr, fp = "geometry_msgs/msg/WrenchStamped", "sensor_msgs/msg/FluidPressure"
    for frame in ("", "eha", "eha/demand_push", "x" * 37):
        msgs = [(T[wr](header=header(5, frame), wrench=W(force=V(x=1.0, y=0.0, z=0.0), torque=V(x=0.0, y=0.0, z=0.0))),
                 wr), (T[fp](header=header(5, frame), fluid_pressure=1e5, variance=0.0), fp)]
        for msg, msgtype in msgs:
            for little in (True, False):
                raw = bytes(STORE.serialize_cdr(msg, msgtype, little_endian=little))
                assert cdr.header_frame_id(raw) == frame.encode(), (frame, msgtype, little)
        assert cdr.header_frame_id(cdr.encode_wrench_stamped(5, frame, [0.0] * 6)) == frame.encode()
    raw = cdr.encode_wrench_stamped(5, "eha", [0.0] * 6)
    assert cdr.header_frame_id(raw[:15]) is None                              # too short for the length
    assert cdr.header_frame_id(raw[:12] + b"\xff\xff\x00\x00" + raw[16:]) is None   # a length beyond the bytes


@pytest.mark.parametrize("damage", [lambda b: b[:-9], lambda b: b[:10], lambda b: b + b"\x00" * 8,
                                    lambda b: b"\x00\x07" + b[2:]])
def test_damaged_message_raises_as_rosbags_does(damage):
    good = [joint(k, position=[1.0]) for k in range(5)]
    bad = damage(good[0])
    with pytest.raises(Exception) as ref:
        STORE.deserialize_cdr(bad, "sensor_msgs/msg/JointState")
    with pytest.raises(type(ref.value)):
        cdr.decode_many(good + [bad] * 3, "sensor_msgs/msg/JointState", "position", STORE)


# ----------------------------------------------------------------------------- pairing in bulk
def parts_stream(rng, n=300, damage=0.01):
    """Parts of n 1 kHz samples on 4 topics, some delayed up to 2 ms, with the damage a recording
    may hold (at ``damage`` times the rates below).
    """
    parts = []
    for k in range(n):
        st = 5 * 10**9 + k * 10**6
        for topic in range(4):
            if rng.random() < damage:
                continue                                   # missing part
            v = float(rng.normal())
            if rng.random() < damage / 2:
                v = math.nan
            log = st + int(rng.integers(0, 3)) * 10**6 * (rng.random() < 0.1)
            parts.append((log, st, topic, v))
            if rng.random() < damage / 3:
                parts.append((log + 2 * 10**6, st, topic, 9.0))   # repeated part
        if rng.random() < damage / 3:
            parts.append((st + 80 * 10**6, st, 0, 1.0))            # very late part
    parts.sort(key=lambda p: p[0])
    return [p[1:] for p in parts]


def run_both(parts, chunk, window_ns=50 * 10**6, limit=200, bounds=None, restart_ns=None):
    one, bulk = (StampPairer(4, window_ns, limit, bounds, restart_ns) for _ in range(2))
    rows = [r for s, i, v in parts for r in one.add(s, i, v)] + one.finish()
    got_s, got_v = [], []
    for a in range(0, len(parts), chunk):
        s, i, v = zip(*parts[a:a + chunk])
        st, vals = bulk.add_many(s, i, v)
        got_s.append(st)
        got_v.append(vals)
    tail = bulk.finish()
    got_s = np.concatenate(got_s + [np.array([r[0] for r in tail], dtype=np.int64)])
    got_v = np.concatenate(got_v + [np.array([r[1] for r in tail], dtype=float).reshape(-1, 4)])
    np.testing.assert_array_equal(got_s, [r[0] for r in rows])
    np.testing.assert_array_equal(got_v, np.array([r[1] for r in rows], dtype=float).reshape(-1, 4))
    assert ((bulk.dropped, bulk.released, bulk.last, bulk.implausible, bulk.restarts)
            == (one.dropped, one.released, one.last, one.implausible, one.restarts))


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("chunk", [1, 7, 64, 400, 5000])
def test_add_many_equals_add(seed, chunk):
    run_both(parts_stream(np.random.default_rng(seed), damage=0.01 if seed % 2 else 0.0005), chunk)


@pytest.mark.parametrize("chunk", [3, 50, 1000])
def test_add_many_regular_and_limits(chunk):
    clean = [(5 * 10**9 + k * 10**6, t, float(k)) for k in range(500) for t in range(4)]
    run_both(clean, chunk)
    lagging = [(5 * 10**9 + k * 10**6, t, float(k)) for k in range(500) for t in (1, 2, 3)]
    lagging += [(5 * 10**9 + k * 10**6, 0, float(k)) for k in range(500)]      # one topic a whole file late
    run_both(lagging, chunk)
    run_both(lagging, chunk, limit=30)
    run_both(lagging, chunk, window_ns=5 * 10**6)


@pytest.mark.parametrize("chunk", [7, 400])
def test_add_many_with_plausibility_bounds_and_a_restart(chunk):
    """Values beyond a bound dropped and counted as implausible, and a jump back in time
    restarting the pairing, the same in bulk as part by part.
    """
    rng = np.random.default_rng(3)
    parts = parts_stream(rng, damage=0.0)
    parts = [(s, i, 5.0 if rng.random() < 0.02 else v) for s, i, v in parts]   # beyond the bound 4
    parts += [(s - 2 * 10**9, i, v) for s, i, v in parts_stream(rng, n=50, damage=0.0)]  # restarted source
    run_both(parts, chunk, bounds=(4.0,) * 4, restart_ns=50 * 10**6)
    one = StampPairer(4, 50 * 10**6, 200, (4.0,) * 4, 50 * 10**6)
    for s, i, v in parts:
        one.add(s, i, v)
    assert one.implausible > 0 and one.restarts == 1


def test_live_decoder_equals_the_typed_path_and_the_encoder_rclpy():
    """``MessageDecoder`` (what the live nodes decode raw takes with) gives rclpy's typed values for the
    input messages as rclpy serializes them (trailing bytes after empty arrays included), and
    ``encode_wrench_stamped`` is read back by rclpy as the message it stands for.
    """
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    rng = np.random.default_rng(7)
    decoders = {f: cdr.MessageDecoder("sensor_msgs/msg/JointState", (cdr.FIELDS[("sensor_msgs/msg/JointState", f)],),
                                      lambda raw: deserialize_message(raw, JointState))
                for f in ("position", "velocity", "effort")}
    for k in range(300):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
        m.header.frame_id = "eha"[:k % 4]
        m.name = ["j" * (k % 5)] * (k % 3)
        for f in decoders:
            setattr(m, f, rng.normal(size=int(rng.integers(0, 3))).tolist())
        raw = serialize_message(m)
        typed = deserialize_message(raw, JointState)
        for f, decode in decoders.items():
            stamp, (value,) = decode(raw)
            assert stamp == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            want = getattr(typed, f)
            assert value == want[0] if len(want) else math.isnan(value)
    decode = cdr.MessageDecoder("geometry_msgs/msg/WrenchStamped", tuple(range(1, 7)),
                                lambda raw: deserialize_message(raw, WrenchStamped))
    for k, frame in enumerate(("", "e", "eh", "eha", "eha_", "load_sim")):
        values = rng.normal(size=6).tolist()
        raw = cdr.encode_wrench_stamped(10**9 * k + 17, frame, values)
        typed = deserialize_message(raw, WrenchStamped)
        assert typed.header.frame_id == frame and typed.header.stamp.sec == k and typed.header.stamp.nanosec == 17
        w = typed.wrench
        assert [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z] == values
        assert decode(raw) == (10**9 * k + 17, tuple(values)) == decode._slow(raw)
        assert decode(serialize_message(typed)) == decode(raw)
    # bytes the layout does not fit (a damaged length) go to the typed path, which raises for them
    bad = bytearray(cdr.encode_wrench_stamped(5, "eha", [0.0] * 6))
    bad[12] = 200
    with pytest.raises(Exception):
        decode(bytes(bad))


def write_disordered(path, storage, n, other_at, big_at=None, compression=None):
    """``n`` messages of the inputs and one more topic (inserted at ``other_at`` of the topics), log
    times out of order and tied across topics, some messages longer; ``big_at``: (topic index,
    message number) of one message too large for an SQLite3 page; ``compression``: zstd per
    "message" or of the "file".
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    rng = np.random.default_rng(5)
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    topics = list(REQUIRED.items())
    topics.insert(other_at, ("/eha/other", ("sensor_msgs/msg/JointState", "position")))
    writer = Writer(path, version=9, storage_plugin=plugin)
    if compression:
        writer.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with writer:
        conns = [writer.add_connection(t, mt, typestore=STORE) for t, (mt, _) in topics]
        for k in range(n):
            log = 10**9 + int(rng.integers(0, 40)) * 10**6 + k * 10**5      # ties and disorder in log time
            i = int(rng.integers(len(conns)))
            names = ("eha",) if k % 5 else ("eha", "a-longer-joint-name")
            if big_at is not None and k == big_at[1]:
                i, names = big_at[0], ("x" * 6000,)
            field = topics[i][1][1]
            writer.write(conns[i], log, joint(10**9 + k * 10**6, names=names, **{field: [rng.normal()]}))
    return path


def assert_bulk_reading_is_rosbags(path):
    """``recordings._decoded_batches`` yields what ``rosbags``' ``Reader.messages`` does, in its order."""
    from eha_fdd.io import recordings

    with Reader(path) as reader:
        wanted = [c for c in reader.connections if c.topic in REQUIRED]
        fields = {c.id: REQUIRED[c.topic] for c in wanted}
        want = [(c.id, *cdr.decode_one(raw, *fields[c.id], STORE)) for c, _, raw in reader.messages(connections=wanted)]
    with recordings._light_reader(path) as reader:
        wanted = [c for c in reader.connections if c.topic in REQUIRED]
        fields = {c.id: REQUIRED[c.topic] for c in wanted}
        got = []
        for cids, stamps, values in recordings._decoded_batches(reader, wanted, fields, STORE):
            got += zip(cids.tolist(), stamps.tolist(), values.tolist())
    assert [(c, s) for c, s, _ in got] == [(c, s) for c, s, _ in want]
    np.testing.assert_array_equal([v for *_, v in got], [v for *_, v in want])


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("batch", [7, 40_000])
@pytest.mark.parametrize("other_at", [4, 1])
def test_bulk_reading_is_rosbags_order_and_values(tmp_path, monkeypatch, storage, batch, other_at):
    """The bulk readers (SQLite3 pages, MCAP chunk indexes) yield what ``rosbags``' ``Reader.messages``
    does, in its order: log times written out of order and tied across topics, messages of several
    byte lengths on one topic, a topic not read between, added after the inputs or among them
    (SQLite3: the topic ids read are a range, or not).
    """
    from eha_fdd.io import recordings

    monkeypatch.setattr(recordings, "BATCH_MESSAGES", batch)
    assert_bulk_reading_is_rosbags(write_disordered(tmp_path / "bag", storage, 300, other_at))


@pytest.mark.parametrize("compression", ["message", "file"])
def test_bulk_reading_of_compressed_sqlite3(tmp_path, compression):
    """Zstd per message (read through ``rosbags``) or of the whole file (its pages read once decompressed)."""
    assert_bulk_reading_is_rosbags(write_disordered(tmp_path / "bag", "sqlite3", 3000, 1, compression=compression))


@pytest.mark.parametrize("big_on", [None, 1, 2])
def test_sqlite_pages_are_sqlites_rows(tmp_path, monkeypatch, big_on):
    """The messages read from an SQLite3 file's pages are SQLite's ``ORDER BY timestamp, id`` rows of
    the topics read, over b-trees of two levels (the index's interior cells hold keys too). A message
    too large for its page (``big_on``: on the topic not read, 1, or on one read, 2) changes nothing
    when not read; when read, the pages stop before it and SQLite reads on: the same rows.
    """
    import sqlite3

    from eha_fdd.io import recordings, sqlite_file

    path = write_disordered(tmp_path / "bag", "sqlite3", 12_000, 1, None if big_on is None else (big_on, 7000))
    (db3,) = path.glob("*.db3")
    db = sqlite3.connect(db3)
    ids = [i for i, name in db.execute("SELECT id, name FROM topics") if name in REQUIRED]
    want = db.execute(f"SELECT topic_id, data FROM messages WHERE topic_id IN ({','.join(map(str, ids))}) "
                      "ORDER BY timestamp, id").fetchall()
    buf = np.fromfile(db3, dtype=np.uint8)
    pages = sqlite_file.MessagePages(buf, *sqlite_file.roots(db))
    assert (pages.items < 0).any() and len(pages.leaf_first) > 1      # interior pages in both trees
    read = np.zeros(max(ids) + 1, dtype=bool)
    read[ids] = True
    got = []
    try:
        for topics, starts, lengths in pages.batches(read, 1000):
            got += [(t, bytes(buf[s:s + n])) for t, s, n in zip(topics.tolist(), starts.tolist(), lengths.tolist())]
    except sqlite_file.Unread as e:
        assert big_on == 2 and e.after is not None
        big = next(i for i, (_, data) in enumerate(want) if len(data) > 6000)
        assert got == want[:len(got)] and 0 < len(got) <= big < len(got) + 1000    # stopped in the big one's batch
    else:
        assert big_on != 2 and got == want
    monkeypatch.setattr(recordings, "BATCH_MESSAGES", 700)
    assert_bulk_reading_is_rosbags(path)


def test_sqlite_integers_and_varints_to_the_last_byte():
    """Big-endian integers and SQLite varints read at once (8 bytes from each offset) are the bytes'
    own, at every offset of a buffer up to its last bytes (past which nothing is read).
    """
    from eha_fdd.io import sqlite_file

    raw = np.random.default_rng(7).integers(0, 256, 64, dtype=np.uint8)
    raw[40:49] = 0xFF                    # a 9-byte varint
    b = sqlite_file._Bytes(raw)
    data = raw.tobytes()
    types = np.array([1, 2, 3, 4, 5, 6, 8, 9])
    widths = sqlite_file._WIDTHS[types]
    for pos in range(len(raw)):
        fits = pos + widths <= len(raw)
        got = b.integers(np.full(fits.sum(), pos), types[fits], widths[fits])
        want = [int.from_bytes(data[pos:pos + w], "big", signed=True) if w else int(t == 9)
                for t, w in zip(types[fits], widths[fits])]
        assert got.tolist() == want
        value, n = 0, 0
        while n < 9 and pos + n < len(raw):
            byte = data[pos + n]
            n += 1
            value = (value << 8 | byte) if n == 9 else (value << 7 | byte & 0x7F)
            if n < 9 and byte < 0x80:
                break
        else:
            if n < 9:
                continue                  # runs past the end: not a varint
        got, end = b.varint(np.array([pos]))
        assert (int(got[0]) & (2**64 - 1), int(end[0])) == (value & (2**64 - 1), pos + n)
