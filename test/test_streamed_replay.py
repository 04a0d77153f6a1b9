"""Streamed reading and replay equal the whole-recording, message-by-message reference.

The reference below is the reader as it was before batching: ``rosbags`` ``deserialize_cdr`` of
every message, fed part by part to ``StampPairer.add``. The streamed reader (MCAP message
indexes, bulk CDR, bulk pairing, batch by batch) must give the same samples, drops and load
force, for any batch size; the detector run batch by batch the same output as over the whole.
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from eha_fdd.io import recordings
from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.pairing import StampPairer
from eha_fdd.core.params import DetectorParams, PlausibilityParams, ServiceParams
from eha_fdd.core.pipeline import BATCH_FIELDS, Detector
from eha_fdd import contract
from eha_fdd.io.recordings import COLUMNS, LOAD_FORCE_TOPIC, REQUIRED, read_recording, stream_recording, write_recording
from eha_fdd.io.replay import replay_verdict
from test_recordings import CONTRACT, JOINT, STORE, build_bag, joint, regular_records

BAGS = sorted(p for p in (Path(__file__).resolve().parent.parent / "bags").iterdir() if p.is_dir())


_REFERENCE: dict = {}


def reference_read(path, service=None):
    key = (str(path), repr(service))
    if key not in _REFERENCE:
        _REFERENCE[key] = _reference_read(path, service)
    return _REFERENCE[key]


def _reference_read(path, service):
    svc = service or ServiceParams()
    # the live detector's rule: plausibility bounds, and a jump back beyond max_gap_s restarts
    pairer = StampPairer(4, int(round(svc.reorder_window_s * 1e9)), svc.pending_limit,
                         PlausibilityParams().bounds(contract.INPUT_PARTS),
                         int(round(svc.max_gap_s * 1e9)))
    index = {t: i for i, t in enumerate(REQUIRED)}
    force, rows = {}, []
    with Reader(path) as reader:
        wanted = [c for c in reader.connections if c.topic in REQUIRED or c.topic == LOAD_FORCE_TOPIC]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = STORE.deserialize_cdr(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if conn.topic == LOAD_FORCE_TOPIC:
                force.setdefault(stamp, float(msg.wrench.force.x))
                continue
            values = getattr(msg, REQUIRED[conn.topic][1])
            rows += pairer.add(stamp, index[conn.topic], float(values[0]) if len(values) else math.nan)
    rows += pairer.finish()
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    values = np.array([r[1] for r in rows], dtype=float).reshape(-1, 4)
    load = np.array([force.get(int(s), math.nan) for s in stamps]) if force else None
    return stamps, values, pairer.dropped, load


def assert_reads_as_reference(path, service=None):
    stamps, values, dropped, load = reference_read(path, service)
    s = read_recording(path, service)
    np.testing.assert_array_equal(s.stamp_ns, stamps)
    got = np.column_stack([getattr(s, name) for name in COLUMNS])
    assert got.tobytes() == values.tobytes()
    assert s.dropped == dropped
    assert (s.load_force_n is None) == (load is None)
    if load is not None:
        assert s.load_force_n.tobytes() == load.tobytes()
    batches = list(stream_recording(path, service))
    np.testing.assert_array_equal(np.concatenate([b.stamp_ns for b in batches]), stamps)
    assert batches[-1].dropped == dropped
    return s


@pytest.fixture(params=[97, recordings.BATCH_MESSAGES], ids=lambda n: f"batch{n}")
def batch(request, monkeypatch):
    monkeypatch.setattr(recordings, "BATCH_MESSAGES", request.param)
    return request.param


@pytest.mark.parametrize("batch_messages", [3001, recordings.BATCH_MESSAGES])
@pytest.mark.parametrize("bag", BAGS, ids=[b.name for b in BAGS])
def test_reference_bags(bag, batch_messages, monkeypatch):
    monkeypatch.setattr(recordings, "BATCH_MESSAGES", batch_messages)
    assert len(assert_reads_as_reference(bag).stamp_ns) == 13000


@pytest.fixture(scope="module")
def signals():
    return simulate(with_(table_case(9), start_s=19.5, end_s=23.0))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_recording_with_gap_and_optional_topics(signals, tmp_path, storage, batch):
    keep = np.ones(len(signals["t"]), dtype=bool)
    keep[1200:1300] = False                          # 100 ms missing: the detector restarts
    path = write_recording(tmp_path / "bag", {k: v[keep] for k, v in signals.items()}, storage=storage)
    assert_reads_as_reference(path)


def damaged_records(rng):
    recs = regular_records(n=3000, delay_ns={"/eha/torque_command": 2_000_000},
                           jitter={"/eha/position": 3_000_000}, rng=rng,
                           skip={("/eha/motor_speed", 11), ("/eha/position_reference", 2500)})
    recs.append(("/eha/position", recs[400][1] + 60_000_000, recs[400][2], 5.0))   # late repeat
    recs.append(("/eha/motor_speed", recs[900][1] + 1, recs[900][2], 5.0))         # duplicate
    return recs


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_damaged_and_jittered_inputs(tmp_path, storage, batch):
    path = build_bag(tmp_path / "bag", damaged_records(np.random.default_rng(5)), storage)
    s = assert_reads_as_reference(path)
    assert s.dropped >= 3
    assert_reads_as_reference(path, ServiceParams(reorder_window_s=0.002, pending_limit=3))


def test_chunks_written_out_of_time_order(tmp_path, batch):
    # one topic after another: the MCAP chunks overlap in time and rosbags merges them
    recs = sorted(regular_records(n=8000), key=lambda r: list(CONTRACT).index(r[0]))
    path = build_bag(tmp_path / "bag", recs)
    with Reader(path) as reader:
        chunks = reader.storage.storages[0].chunks
        assert len(chunks) >= 2 and chunks[0].message_end_time > chunks[1].message_start_time
    assert_reads_as_reference(path, ServiceParams(pending_limit=10_000, reorder_window_s=10.0))


def test_chunk_whose_index_disagrees_is_read_by_rosbags(signals, tmp_path, monkeypatch):
    src = write_recording(tmp_path / "src", signals, with_optional=False)
    path = tmp_path / "bag"
    shutil.copytree(src, path)
    with Reader(path) as reader:
        chunk = reader.storage.storages[0].chunks[1]
        offset = next(iter(chunk.message_index_offsets.values()))
    (f,) = path.glob("*.mcap")
    data = bytearray(f.read_bytes())
    data[offset + 15 + 16 * 5 + 8] ^= 0x40            # one message offset in the index: now wrong
    f.write_bytes(bytes(data))
    read_chunk = recordings._chunk_batch
    disagreed = []

    def watched(*args):
        out = read_chunk(*args)
        disagreed.append(out is None)
        return out

    monkeypatch.setattr(recordings, "_chunk_batch", watched)
    assert_reads_as_reference(path)
    assert any(disagreed) and not all(disagreed)


def test_big_endian_messages_decoded_by_rosbags(tmp_path):
    path = tmp_path / "bag"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, JOINT, typestore=STORE) for t in CONTRACT}
        for topic, log, st, value in regular_records(n=200):
            msg = joint(st, CONTRACT[topic][1], value)
            w.write(conns[topic], log, STORE.serialize_cdr(msg, JOINT, little_endian=(st // 10**6) % 3 != 0))
    assert len(assert_reads_as_reference(path).stamp_ns) == 200


# ----------------------------------------------------------------------------- detector over batches
def test_detector_over_batches_equals_whole_run(signals):
    stamps = np.round(signals["t"] * 1e9).astype(np.int64)
    stamps[1500:] += 80_000_000                        # a gap (> max_gap_s) at a batch boundary
    stamps[2700:] += 60_000_000                        # and one inside a batch
    cols = [signals[k] for k in ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")]
    whole = Detector(DetectorParams()).run(*cols, stamps)
    det = Detector(DetectorParams())
    cuts = [0, 1, 999, 1500, 2000, len(stamps)]
    parts = [det.run(*(c[a:b] for c in cols), stamps[a:b]) for a, b in zip(cuts, cuts[1:])]
    for name in BATCH_FIELDS:
        assert np.concatenate([p[name] for p in parts]).tobytes() == whole[name].tobytes(), name
    assert det.gaps.gaps == 2


@pytest.mark.parametrize("bag", BAGS[:2], ids=[b.name for b in BAGS[:2]])
def test_streamed_verdict_equals_whole_run(bag, monkeypatch):
    s = read_recording(bag)
    whole = Detector(DetectorParams()).run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m, s.stamp_ns)
    monkeypatch.setattr(recordings, "BATCH_MESSAGES", 4001)
    k = whole["jam_index"]
    assert replay_verdict(bag, DetectorParams()) == {
        "jam": k >= 0, "jam_stamp": float(s.stamp_s[k]) if k >= 0 else None, "samples": 13000, "dropped": 0,
        "duration_s": 13.0}
