"""Long 1 kHz contract recordings for the replay benchmarks, made cheaply: 10 s of Table 5.1
case 9 simulated once, its messages repeated with shifted stamps.

``contract_bag``: the four input topics as the project writes them (one sample's four messages in
turn, log time = stamp). ``field_bag``: as a rig's own recorder writes them (``ros2 bag record``):
seven publishers (the inputs, the load cell, both chamber pressures), each topic reaching the
recorder with its own latency and jitter (log time = arrival, so arrival order is not stamp
order across topics), stalls that deliver a burst late, full JointState messages (all three
arrays, another joint name, empty frame_id), rosbag2's default storage layouts: MCAP in 768 KiB
chunks (the mcap library's default chunk size, which rosbag2 keeps), zstd-compressed (rosbag2's
default) or not, SQLite3 rows in arrival order, plain or zstd file-compressed.

Written under /tmp (never the repository) and reused when already there.
"""
from __future__ import annotations

import shutil
import struct
import sys
import tempfile
from pathlib import Path

# this checkout's eha_fdd, not whichever one the environment installed (an editable install elsewhere)
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer  # noqa: E402

from eha_fdd import contract  # noqa: E402
from eha_fdd.bench.scenarios import table_case, with_  # noqa: E402
from eha_fdd.bench.simulate import REQUIRED_SIGNALS, simulate  # noqa: E402
from eha_fdd.io.recordings import REQUIRED, _typestore, write_recording  # noqa: E402

ROOT = Path(tempfile.gettempdir()) / "eha_fdd_bench"
TILE_S = 10


def _unmade(path: Path) -> Path | None:
    """None if the bag at ``path`` was made whole before; else its marker file to write once it is,
    with anything a stopped run left there removed.
    """
    done = path / "complete"
    if done.is_file():
        return None
    shutil.rmtree(path, ignore_errors=True)
    ROOT.mkdir(exist_ok=True)
    return done


def contract_bag(minutes: float, storage: str) -> Path:
    """A recording of the four required topics only, ``minutes`` long (whole tiles of 10 s)."""
    path = ROOT / f"contract-{minutes:g}min-{storage}"
    done = _unmade(path)
    if done is None:
        return path
    with tempfile.TemporaryDirectory(dir=ROOT) as tmp:
        tile = write_recording(Path(tmp) / "tile", simulate(with_(table_case(9), start_s=17.0, end_s=17.0 + TILE_S)),
                               storage="mcap", with_optional=False)
        with Reader(tile) as reader:
            conns = [c for c in reader.connections if c.topic in REQUIRED]
            msgs = [(c.topic, log, bytearray(raw)) for c, log, raw in reader.messages(connections=conns)]
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        out = {t: writer.add_connection(t, mt, typestore=_typestore()) for t, (mt, _) in REQUIRED.items()}
        stamp = struct.Struct("<iI")                     # header.stamp: the first field after the CDR header
        for k in range(int(round(minutes * 60 / TILE_S))):
            shift = k * TILE_S * 1_000_000_000
            for topic, log, raw in msgs:
                sec, nsec = stamp.unpack_from(raw, 4)
                ns = sec * 1_000_000_000 + nsec + shift
                stamp.pack_into(raw, 4, ns // 1_000_000_000, ns % 1_000_000_000)
                writer.write(out[topic], log + shift, bytes(raw))
                stamp.pack_into(raw, 4, sec, nsec)
    done.write_text("")
    return path


MCAP_CHUNK_BYTES = 768 * 1024            # mcap::McapWriterOptions' default chunkSize (rosbag2 keeps it)
# the rig's publishers: topic -> signal; latency to the recorder [ms]: base + exponential jitter
FIELD_TOPICS = {**REQUIRED_SIGNALS, contract.LOAD_FORCE: "load_force_n", contract.PRESSURES[0]: "pressure_a_pa",
                contract.PRESSURES[1]: "pressure_b_pa"}
FIELD_LATENCY_MS = (0.4, 1.6, 0.9, 3.1, 0.7, 2.2, 2.4)
JITTER_MS = 0.3
STALL_EVERY_S, STALL_MS = 2.0, 12.0      # now and then one publisher stalls and delivers a burst


def field_bag(minutes: float, storage: str, compressed: bool) -> Path:
    """A recording of ``minutes`` (whole 10 s tiles) as a rig's recorder writes it (module docstring)."""
    path = ROOT / f"field-{minutes:g}min-{storage}{'-zstd' if compressed else ''}"
    done = _unmade(path)
    if done is None:
        return path
    sig = simulate(with_(table_case(9), start_s=17.0, end_s=17.0 + TILE_S))
    store = _typestore()
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    rng = np.random.default_rng(16)
    tile: list[tuple[int, list[bytes]]] = []        # per topic: its messages' raw CDR, one per sample
    stamps = np.round(sig["t"] * 1e9).astype(np.int64)
    for topic, key in FIELD_TOPICS.items():
        raws = []
        for ns, v in zip(stamps.tolist(), np.asarray(sig[key]).tolist()):
            header = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="")
            if topic.msgtype == contract.JOINT_STATE:
                arrays = {f: np.array([v if f == topic.field else 0.0]) for f in ("position", "velocity", "effort")}
                msg = T[topic.msgtype](header=header, name=["actuator_1"], **arrays)
            elif topic.msgtype == contract.WRENCH_STAMPED:
                V3 = T["geometry_msgs/msg/Vector3"]
                msg = T[topic.msgtype](header=header, wrench=T["geometry_msgs/msg/Wrench"](
                    force=V3(x=v, y=0.0, z=0.0), torque=V3(x=0.0, y=0.0, z=0.0)))
            else:
                msg = T[topic.msgtype](header=header, fluid_pressure=v, variance=0.0)
            raws.append(store.serialize_cdr(msg, topic.msgtype))
        tile.append(raws)
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    writer = Writer(path, version=9, storage_plugin=plugin)
    if compressed:
        writer.set_compression(CompressionMode.STORAGE if storage == "mcap" else CompressionMode.FILE,
                               CompressionFormat.ZSTD)
    stamp = struct.Struct("<iI")
    n_tiles = int(round(minutes * 60 / TILE_S))
    tile_ns = TILE_S * 1_000_000_000
    with writer:
        conns = [writer.add_connection(t.path, t.msgtype, typestore=store) for t in FIELD_TOPICS]
        # (log time, topic, sample, shift) arriving after the next tile starts
        carry: list[tuple[int, int, int, int]] = []
        for k in range(n_tiles + 1):
            msgs = carry
            if k < n_tiles:
                for i, raws in enumerate(tile):
                    lat_ms = FIELD_LATENCY_MS[i] + rng.exponential(JITTER_MS, len(raws))
                    for s0 in np.arange(rng.uniform(0, STALL_EVERY_S * len(tile)), TILE_S, STALL_EVERY_S * len(tile)):
                        since_ms = (stamps - stamps[0]) / 1e6 - s0 * 1e3
                        stalled = (since_ms >= 0) & (since_ms < STALL_MS)
                        lat_ms[stalled] += STALL_MS - since_ms[stalled]     # held, then delivered at once
                    # one topic's messages arrive in their order (a reliable DDS stream)
                    logs = np.maximum.accumulate(stamps + k * tile_ns + np.round(lat_ms * 1e6).astype(np.int64))
                    msgs += [(log, i, j, k * tile_ns) for j, log in enumerate(logs.tolist())]
            msgs.sort()
            limit = int(stamps[0]) + (k + 1) * tile_ns if k < n_tiles else msgs[-1][0] + 1
            cut = next((n for n, m in enumerate(msgs) if m[0] >= limit), len(msgs))
            for log, i, j, shift in msgs[:cut]:
                raw = bytearray(tile[i][j])
                ns = int(stamps[j]) + shift                 # header.stamp: the first field after the CDR header
                stamp.pack_into(raw, 4, ns // 1_000_000_000, ns % 1_000_000_000)
                writer.write(conns[i], log, bytes(raw))
                if storage == "mcap" and writer.storage.chunk.bio.tell() >= MCAP_CHUNK_BYTES:
                    writer.storage.close_chunk()            # rosbags' own writer closes at 1 MiB
            carry = msgs[cut:]
    done.write_text("")
    return path
