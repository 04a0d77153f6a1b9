"""rosbag2 recordings of the interface contract: round trip, contract layout, pairing, errors."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.params import ServiceParams
from eha_fdd.io.recordings import (GROUND_TRUTH_FILE, REQUIRED, RecordingError, read_ground_truth,
                                   read_recording, recorded_lock, write_recording)

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
JOINT = "sensor_msgs/msg/JointState"
CONTRACT = {  # interface contract v1: topic -> (type, field)
    "/eha/position": (JOINT, "position"),
    "/eha/motor_speed": (JOINT, "velocity"),
    "/eha/torque_command": (JOINT, "effort"),
    "/eha/position_reference": (JOINT, "position"),
}
SIGNAL_OF = {"/eha/position": "position_m", "/eha/motor_speed": "speed_rad_per_s",
             "/eha/torque_command": "torque_n_m", "/eha/position_reference": "reference_m"}
OPTIONAL = {"/eha/pressure_a": "pressure_a_pa", "/eha/pressure_b": "pressure_b_pa",
            "/load_sim/pressure_a": "load_sim_pressure_a_pa", "/load_sim/pressure_b": "load_sim_pressure_b_pa"}
GROUND_TRUTH = {"jammed": True, "jam_stamp": 19.7, "motion_start_stamp": 20.0}


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def signals():
    """2 s of case 1 around the lock (19.7 s) and the motion start (20 s)."""
    return simulate(with_(table_case(1), start_s=19.0, end_s=21.0))


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def bag(request, signals, tmp_path_factory):
    path = tmp_path_factory.mktemp(f"rec-{request.param}") / "bag"
    write_recording(path, signals, storage=request.param, ground_truth=GROUND_TRUTH)
    return request.param, path


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def joint(ns: int, field: str, value: float):
    arrays = dict(position=np.zeros(0), velocity=np.zeros(0), effort=np.zeros(0))
    arrays[field] = np.array([value], dtype=float)
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                      frame_id="eha")
    return T[JOINT](header=header, name=["eha"], **arrays)


def build_bag(path: Path, records, storage=StoragePlugin.MCAP, types=None):
    """records: (topic, log_ns, stamp_ns, value) in file order; JointState unless ``types`` says."""
    types = types or {}
    topics = list(dict.fromkeys([r[0] for r in records] + list(types)))
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {t: w.add_connection(t, types.get(t, JOINT), typestore=STORE) for t in topics}
        for topic, log, st, value in records:
            mt = types.get(topic, JOINT)
            if mt == JOINT:
                msg = joint(st, CONTRACT.get(topic, (JOINT, "position"))[1], value)
            else:
                msg = T[mt](data=value)
            w.write(conns[topic], log, STORE.serialize_cdr(msg, mt))
    return path


BASE = 5 * 10**9
N = 40


def value_of(topic: str, k: int) -> float:
    return (1000.0 * list(CONTRACT).index(topic) + k + 0.25) * 1e-5   # within the plausibility bounds


def regular_records(n=N, delay_ns=None, jitter=None, skip=(), rng=None):
    """Make n samples at 1 kHz on the four topics; value = (1000*topic index + k + 0.25) * 1e-5."""
    delay_ns = delay_ns or {}
    recs = []
    for k in range(n):
        st = BASE + k * 1_000_000
        for topic in CONTRACT:
            if (topic, k) in skip:
                continue
            log = st + delay_ns.get(topic, 0)
            if jitter and topic in jitter:
                log += int(rng.integers(0, jitter[topic]))
            recs.append((topic, log, st, value_of(topic, k)))
    return recs


def expected_columns(ks):
    ks = np.asarray(list(ks))
    return {t: (1000.0 * i + ks + 0.25) * 1e-5 for i, t in enumerate(CONTRACT)}


def assert_samples(s, ks):
    ks = list(ks)
    np.testing.assert_array_equal(np.round(s.stamp_s * 1e9).astype(np.int64),
                                  BASE + 1_000_000 * np.asarray(ks, dtype=np.int64))
    exp = expected_columns(ks)
    np.testing.assert_array_equal(s.position_m, exp["/eha/position"])
    np.testing.assert_array_equal(s.speed_rad_per_s, exp["/eha/motor_speed"])
    np.testing.assert_array_equal(s.torque_n_m, exp["/eha/torque_command"])
    np.testing.assert_array_equal(s.reference_m, exp["/eha/position_reference"])


# ----------------------------------------------------------------------------- round trip
def test_round_trip_values_exact(bag, signals):
    _, path = bag
    s = read_recording(path)
    n = len(signals["t"])
    assert len(s.stamp_s) == n == 2000 and s.dropped == 0
    np.testing.assert_array_equal(s.position_m, signals["position_m"])
    np.testing.assert_array_equal(s.speed_rad_per_s, signals["speed_rad_per_s"])
    np.testing.assert_array_equal(s.torque_n_m, signals["torque_n_m"])
    np.testing.assert_array_equal(s.reference_m, signals["reference_m"])
    np.testing.assert_allclose(s.stamp_s, signals["t"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(np.round(s.stamp_s * 1e9).astype(np.int64),
                                  np.round(signals["t"] * 1e9).astype(np.int64))
    assert s.load_force_n is not None
    np.testing.assert_array_equal(s.load_force_n, signals["load_force_n"])
    assert read_ground_truth(path) == GROUND_TRUTH


def test_contract_layout_with_plain_rosbags(bag, signals):
    storage, path = bag
    assert (path / "metadata.yaml").is_file()
    assert (path / GROUND_TRUTH_FILE).is_file()
    truth = json.loads((path / GROUND_TRUTH_FILE).read_text())
    assert truth["jam_stamp"] == 19.7
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for topic, (msgtype, _) in CONTRACT.items():
            assert types[topic] == msgtype
        assert types["/eha/load_force"] == "geometry_msgs/msg/WrenchStamped"
        for topic in OPTIONAL:
            assert types[topic] == "sensor_msgs/msg/FluidPressure"
        assert types["/load_sim/position"] == JOINT and types["/load_sim/valve_command"] == JOINT
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert all(counts[t] == 2000 for t in types)
        k_check = {0, 700, 1999}       # first sample, the lock instant, last sample
        stamps_per_k: dict[int, dict[str, int]] = {k: {} for k in k_check}
        wanted = list(reader.connections)
        ns_grid = {int(round(t * 1e9)): k for k, t in enumerate(signals["t"]) if k in k_check}
        for conn, _, raw in reader.messages(connections=wanted):
            msg = STORE.deserialize_cdr(raw, conn.msgtype)
            st = stamp_ns(msg)
            k = ns_grid.get(st)
            if k is None:
                continue
            stamps_per_k[k][conn.topic] = st
            if conn.topic in CONTRACT:
                field = CONTRACT[conn.topic][1]
                for other in ("position", "velocity", "effort"):
                    assert len(getattr(msg, other)) == (1 if other == field else 0)
                assert getattr(msg, field)[0] == signals[SIGNAL_OF[conn.topic]][k]
            elif conn.topic == "/eha/load_force":
                assert msg.wrench.force.x == signals["load_force_n"][k]
            elif conn.topic in OPTIONAL:
                assert msg.fluid_pressure == signals[OPTIONAL[conn.topic]][k]
        for k, per in stamps_per_k.items():
            assert set(CONTRACT) <= set(per)
            assert len({per[t] for t in CONTRACT}) == 1        # same header.stamp on the four topics
    # units: SI metres (about 0.05 m), not millimetres; pressures in Pa
    s = read_recording(path)
    assert 0.049 < s.position_m.mean() < 0.051 and 0.049 < s.reference_m.mean() < 0.051
    assert 1e6 < signals["pressure_a_pa"].mean() < 3e7


def test_write_without_optional_topics(signals, tmp_path):
    path = write_recording(tmp_path / "bag", signals, with_optional=False)
    with Reader(path) as reader:
        assert {c.topic for c in reader.connections} == set(CONTRACT) | {"/eha/load_force"}
    assert read_ground_truth(path) is None
    assert len(read_recording(path).stamp_s) == 2000


def test_recorded_lock_from_ground_truth_or_the_bench_topic(bag, signals, tmp_path):
    """A live recording of the bench has /bench/locked (latched Bool, no stamp: its log time) and
    no ground truth file; a simulated one has the file and no topic.
    """
    storage = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[bag[0]]
    assert recorded_lock(bag[1]) == "its ground_truth.json says the rod was locked from stamp 19.7 s"
    assert recorded_lock(write_recording(tmp_path / "free", signals, with_optional=False)) is None

    def live(name, values):
        with Writer(tmp_path / name, version=9, storage_plugin=storage) as w:
            conn = w.add_connection("/bench/locked", "std_msgs/msg/Bool", typestore=STORE)
            for k, value in enumerate(values):
                raw = STORE.serialize_cdr(T["std_msgs/msg/Bool"](data=value), "std_msgs/msg/Bool")
                w.write(conn, 17 * 10**9 + k * 1_500_000_000, raw)
        return tmp_path / name

    assert recorded_lock(live("free-live", [False])) is None
    assert recorded_lock(live("jammed-live", [False, True])) == \
        "its /bench/locked says the rod was locked from log time 18.500 s"


def test_write_refuses_existing_path(signals, tmp_path):
    d = tmp_path / "bag"
    d.mkdir()
    (d / "keep.txt").write_text("precious")
    with pytest.raises(RecordingError, match="already exists"):
        write_recording(d, signals)
    assert [p.name for p in d.iterdir()] == ["keep.txt"] and (d / "keep.txt").read_text() == "precious"
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(RecordingError):
        write_recording(f, signals)
    assert f.read_text() == "x"


def test_write_rejects_unknown_storage(signals, tmp_path):
    with pytest.raises(RecordingError, match="storage"):
        write_recording(tmp_path / "bag", signals, storage="rosbag1")
    assert not (tmp_path / "bag").exists()


# ----------------------------------------------------------------------------- pairing
@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_pairing_by_stamp_not_arrival(tmp_path, storage):
    rng = np.random.default_rng(7)
    # torque arrives 3 ms late; position jitters by up to 1 ms (out of stamp order among
    # themselves), but every sample completes with its torque, so in stamp order
    recs = regular_records(delay_ns={"/eha/torque_command": 3_000_000}, jitter={"/eha/position": 1_000_000},
                           rng=rng)
    pos_logs = [r[1] - r[2] for r in recs if r[0] == "/eha/position"]
    assert len(set(pos_logs)) > 5
    rng.shuffle(recs)                  # and the file itself is written in shuffled order
    s = read_recording(build_bag(tmp_path / "bag", recs, storage))
    assert s.dropped == 0
    assert_samples(s, range(N))


def test_pairing_whole_topic_delayed(tmp_path):
    recs = regular_records(delay_ns={"/eha/position": 25_000_000})
    # topics written one after another, as a recorder with per-topic buffers might
    recs.sort(key=lambda r: list(CONTRACT).index(r[0]))
    s = read_recording(build_bag(tmp_path / "bag", recs))
    assert s.dropped == 0
    assert_samples(s, range(N))


def test_missing_stamp_on_one_topic_drops_that_sample(tmp_path):
    recs = regular_records(skip={("/eha/motor_speed", 11), ("/eha/position_reference", 30)})
    s = read_recording(build_bag(tmp_path / "bag", recs))
    assert s.dropped == 2
    assert_samples(s, [k for k in range(N) if k not in (11, 30)])


def test_non_finite_value_drops_that_sample(tmp_path):
    recs = []
    for topic, log, st, value in regular_records():
        k = (st - BASE) // 1_000_000
        if (topic, k) == ("/eha/position", 5):
            value = float("nan")
        if (topic, k) == ("/eha/torque_command", 17):
            value = float("inf")
        recs.append((topic, log, st, value))
    s = read_recording(build_bag(tmp_path / "bag", recs))
    assert s.dropped == 2
    assert_samples(s, [k for k in range(N) if k not in (5, 17)])


def test_empty_value_array_drops_that_sample(tmp_path):
    recs = regular_records()
    path = tmp_path / "bag"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, JOINT, typestore=STORE) for t in CONTRACT}
        for topic, log, st, value in recs:
            msg = joint(st, CONTRACT[topic][1], value)
            if topic == "/eha/motor_speed" and st == BASE + 3_000_000:
                msg = joint(st, "position", value)        # speed in the wrong field: velocity empty
            w.write(conns[topic], log, STORE.serialize_cdr(msg, JOINT))
    s = read_recording(path)
    assert s.dropped == 1
    assert_samples(s, [k for k in range(N) if k != 3])


def test_duplicate_stamp_counted_dropped(tmp_path):
    recs = regular_records()
    st = BASE + 9 * 1_000_000
    recs.append(("/eha/position", st + 500_000, st, 99999.0))       # a second /eha/position at stamp 9
    s = read_recording(build_bag(tmp_path / "bag", recs))
    assert s.dropped == 1
    assert_samples(s, range(N))                                       # the first one is used


def test_duplicated_whole_sample_counts_once(tmp_path):
    recs = regular_records()
    st = BASE + 9 * 1_000_000
    recs += [(t, st + 20_000_000, st, value_of(t, 9)) for t in CONTRACT]   # sample 9 re-sent late
    s = read_recording(build_bag(tmp_path / "bag", recs))
    assert_samples(s, range(N))
    assert s.dropped == 1


def _late_position(delay_ns: int):
    recs = []
    for topic, log, st, value in regular_records():
        if topic == "/eha/position" and st == BASE + 12 * 1_000_000:
            log += delay_ns
        recs.append((topic, log, st, value))
    return recs


def test_late_part_within_reorder_window_waits_in_stamp_order(tmp_path):
    # sample 12's position arrives 5 ms late: 13..16 complete first but are held back, not reordered
    s = read_recording(build_bag(tmp_path / "bag", _late_position(5_000_000)))
    assert s.dropped == 0
    assert_samples(s, range(N))
    assert np.all(np.diff(s.stamp_s) > 0)


def test_late_part_beyond_reorder_window_dropped(tmp_path):
    # 20 ms late with a 10 ms reorder window: sample 12 is given up once 23 completes; its late
    # part then counts nothing more
    s = read_recording(build_bag(tmp_path / "bag", _late_position(20_000_000)),
                       ServiceParams(reorder_window_s=0.01))
    assert s.dropped == 1
    assert_samples(s, [k for k in range(N) if k != 12])
    assert np.all(np.diff(s.stamp_s) > 0)


def test_optional_and_foreign_topics_ignored(tmp_path):
    recs = regular_records()
    recs += [("/chatter", BASE + k * 1_000_000, 0, f"hello {k}") for k in range(5)]
    s = read_recording(build_bag(tmp_path / "bag", recs, types={"/chatter": "std_msgs/msg/String"}))
    assert s.dropped == 0 and s.load_force_n is None
    assert_samples(s, range(N))


# ----------------------------------------------------------------------------- errors
def one_line(exc: Exception) -> str:
    msg = str(exc)
    assert "\n" not in msg and msg
    return msg


def test_error_missing_directory(tmp_path):
    with pytest.raises(RecordingError) as e:
        read_recording(tmp_path / "nope")
    assert str(tmp_path / "nope") in one_line(e.value)


def test_error_not_a_rosbag_directory(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x.mcap").write_bytes(b"junk")
    with pytest.raises(RecordingError) as e:
        read_recording(tmp_path / "d")
    assert "metadata.yaml" in one_line(e.value) and str(tmp_path / "d") in str(e.value)


def test_error_missing_required_topic(tmp_path):
    recs = [r for r in regular_records() if r[0] != "/eha/torque_command"]
    path = build_bag(tmp_path / "bag", recs)
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    msg = one_line(e.value)
    assert "/eha/torque_command" in msg and str(path) in msg


def test_error_wrong_type_on_required_topic(tmp_path):
    recs = [r for r in regular_records() if r[0] != "/eha/motor_speed"]
    recs += [("/eha/motor_speed", BASE + k * 1_000_000, 0, float(k)) for k in range(N)]
    path = build_bag(tmp_path / "bag", recs, types={"/eha/motor_speed": "std_msgs/msg/Float64"})
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    msg = one_line(e.value)
    assert "/eha/motor_speed" in msg and "std_msgs/msg/Float64" in msg and JOINT in msg


@pytest.fixture(scope="module")
def mcap_bag(signals, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec-corrupt") / "bag"
    write_recording(path, signals, storage="mcap", with_optional=False)
    return path


def _damaged_copy(src: Path, dst: Path, damage) -> Path:
    shutil.copytree(src, dst)
    (f,) = [p for p in dst.iterdir() if p.suffix in (".mcap", ".db3")]
    f.write_bytes(damage(f.read_bytes()))
    return dst


def _garble(data: bytes, offset: int, n: int = 64) -> bytes:
    b = bytearray(data)
    b[offset:offset + n] = b"\xa5" * n
    return bytes(b)


@pytest.mark.parametrize("damage", [
    pytest.param(lambda b: b[: len(b) // 2], id="truncated"),
    pytest.param(lambda b: b[:100], id="truncated-to-header"),
    pytest.param(lambda b: b"", id="empty"),
    pytest.param(lambda b: _garble(b, 8, 200), id="garbled-header"),
    pytest.param(lambda b: _garble(b, len(b) // 10, len(b) * 8 // 10), id="garbled-data"),
    pytest.param(lambda b: _garble(b, len(b) - 200, 150), id="garbled-summary"),
])
def test_error_corrupt_mcap(mcap_bag, tmp_path, damage):
    path = _damaged_copy(mcap_bag, tmp_path / "bag", damage)
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    assert str(path) in one_line(e.value)


def _silently_truncating_damage(src: Path, work: Path):
    """A 64-byte garble inside a chunk after which plain rosbags stops yielding messages without an
    error: every message it yields deserialises, but it yields fewer than metadata.yaml declares.
    Found by scanning, so that the test does not depend on the byte layout of one rosbags version.
    """
    (f,) = src.glob("*.mcap")
    data = f.read_bytes()
    for off in range(2999, len(data) // 2, 1999):
        shutil.rmtree(work, ignore_errors=True)
        path = _damaged_copy(src, work, lambda b: _garble(b, off))
        try:
            with Reader(path) as reader:
                declared = sum(c.msgcount for c in reader.connections)
                seen = 0
                for conn, _, raw in reader.messages():
                    STORE.deserialize_cdr(raw, conn.msgtype)
                    seen += 1
        except Exception:
            continue
        if seen < declared:
            return path, seen, declared
    return None


def test_error_corrupt_mcap_silently_short(mcap_bag, tmp_path):
    found = _silently_truncating_damage(mcap_bag, tmp_path / "bag")
    if found is None:
        pytest.skip("no silently truncating damage found for this rosbags version")
    path, seen, declared = found
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    assert str(path) in one_line(e.value)


def test_error_corrupt_sqlite3(signals, tmp_path):
    src = write_recording(tmp_path / "src", signals, storage="sqlite3", with_optional=False)
    path = _damaged_copy(src, tmp_path / "bag", lambda b: b[:100] + b"\x00" * (len(b) - 100))
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    assert str(path) in one_line(e.value)


@pytest.mark.parametrize("side, content", [("-wal", b"\x37\x7f\x06\x82" + b"\0" * 28), ("-journal", b"")])
def test_error_sqlite3_with_writes_beside_it(signals, tmp_path, side, content):
    # the storage is read immutable and page by page, which would silently miss a WAL's rows
    path = write_recording(tmp_path / "bag", signals, storage="sqlite3", with_optional=False)
    db = next(path.glob("*.db3"))
    read_recording(path)
    (path / f"{db.name}-shm").write_bytes(b"\0" * 64)      # shared memory alone holds no rows
    (path / f"{db.name}-wal").write_bytes(b"")               # nor an empty WAL
    read_recording(path)
    (path / f"{db.name}{side}").write_bytes(content)
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    assert one_line(e.value) == (f"recording '{path}': {db.name}{side} beside {db.name} holds writes not in it (a "
                                 f"recording that was not closed): `eha-fdd reindex {path}` can merge them")


def test_error_storage_file_missing(mcap_bag, tmp_path):
    path = tmp_path / "bag"
    shutil.copytree(mcap_bag, path)
    for p in path.glob("*.mcap"):
        p.unlink()
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    assert str(path) in one_line(e.value)


def test_required_topics_are_the_contract():
    assert REQUIRED == CONTRACT
