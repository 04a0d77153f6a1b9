"""rosbag2 recordings of the interface contract, read and written with ``rosbags``.

Reading pairs the four required topics by ``header.stamp`` (never by arrival)
with the live detector's rule (``core.pairing``), dropping what it drops:
incomplete, non-finite, duplicated or late samples.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .core.pairing import StampPairer
from .core.params import ServiceParams
from .progress import bar

REQUIRED = {
    "/eha/position": ("sensor_msgs/msg/JointState", "position"),
    "/eha/motor_speed": ("sensor_msgs/msg/JointState", "velocity"),
    "/eha/torque_command": ("sensor_msgs/msg/JointState", "effort"),
    "/eha/position_reference": ("sensor_msgs/msg/JointState", "position"),
}
LOAD_FORCE_TOPIC = "/eha/load_force"
GROUND_TRUTH_FILE = "ground_truth.json"


class RecordingError(ValueError):
    """A recording cannot be read or written; the message names the file or topic."""


def check_bag_dir(path: str | Path) -> Path:
    """The path, if it is a rosbag2 directory; RecordingError naming it otherwise."""
    path = Path(path)
    if not path.is_dir():
        raise RecordingError(f"recording '{path}': no such directory")
    if not (path / "metadata.yaml").is_file():
        raise RecordingError(f"recording '{path}': no metadata.yaml (not a rosbag2 directory)")
    return path


def unreadable(path: Path, exc: Exception) -> RecordingError:
    """The one-line error for a storage file rosbags cannot read (it raises many types)."""
    first = str(exc).splitlines()[0] if str(exc) else "corrupt"
    return RecordingError(f"recording '{path}': cannot be read ({type(exc).__name__}: {first})")


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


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


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_recording(path: str | Path, service: ServiceParams | None = None) -> Samples:
    """Read and pair a contract recording; RecordingError (one line) if it cannot be.

    Parts are fed in log-time order through the same ``StampPairer`` rule as the live
    detector (``service``: its reorder window and pending limit), so a recording gives
    the samples the live node would have processed.
    """
    from rosbags.rosbag2 import Reader

    path = check_bag_dir(path)
    svc = service or ServiceParams()
    pairer = StampPairer(len(REQUIRED), int(round(svc.reorder_window_s * 1e9)), svc.pending_limit)
    index = {topic: i for i, topic in enumerate(REQUIRED)}
    store = _typestore()
    force: dict[int, float] = {}
    rows: list = []
    try:
        with Reader(path) as reader:
            by_topic = {c.topic: c for c in reader.connections}
            for topic, (msgtype, _) in REQUIRED.items():
                conn = by_topic.get(topic)
                if conn is None:
                    raise RecordingError(f"recording '{path}': required topic '{topic}' missing")
                if conn.msgtype != msgtype:
                    raise RecordingError(f"recording '{path}': topic '{topic}' has type {conn.msgtype}, "
                                         f"expected {msgtype}")
            wanted = [by_topic[t] for t in REQUIRED]
            fconn = by_topic.get(LOAD_FORCE_TOPIC)
            if fconn is not None and fconn.msgtype == "geometry_msgs/msg/WrenchStamped":
                wanted.append(fconn)
            counts = {c.id: 0 for c in wanted}
            for conn, _log_ns, raw in bar(reader.messages(connections=wanted), total=sum(c.msgcount for c in wanted),
                                          desc=f"read {path.name}", unit="msg"):
                counts[conn.id] += 1
                msg = store.deserialize_cdr(raw, conn.msgtype)
                stamp = _stamp_ns(msg.header)
                if conn.topic == LOAD_FORCE_TOPIC:
                    force.setdefault(stamp, float(msg.wrench.force.x))
                    continue
                values = getattr(msg, REQUIRED[conn.topic][1])
                rows += pairer.add(stamp, index[conn.topic], float(values[0]) if len(values) else math.nan)
            for c in wanted:  # a damaged chunk can end the iteration early without an error
                if counts[c.id] != c.msgcount:
                    raise RecordingError(f"recording '{path}': topic '{c.topic}' has {counts[c.id]} readable "
                                         f"messages of {c.msgcount} listed in metadata.yaml (corrupt storage)")
    except RecordingError:
        raise
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise unreadable(path, exc) from None
    rows += pairer.finish()
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    arr = np.array([r[1] for r in rows], dtype=float).reshape(-1, 4)
    return Samples(stamp_s=stamps / 1e9, stamp_ns=stamps, position_m=arr[:, 0], speed_rad_per_s=arr[:, 1],
                   torque_n_m=arr[:, 2], reference_m=arr[:, 3], dropped=pairer.dropped,
                   load_force_n=np.array([force.get(int(s), math.nan) for s in stamps]) if force else None)


def write_recording(path: str | Path, signals: dict[str, np.ndarray], storage: str = "mcap",
                    ground_truth: dict | None = None, with_optional: bool = True, compress: bool = False) -> Path:
    """Write bench ``signals`` (``bench.simulate.SIGNALS``) as a contract recording.

    Refuses to touch an existing path. ``ground_truth`` is stored beside the
    storage file as ``ground_truth.json`` (rosbag2 readers ignore extra files).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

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

    topics = [(topic, msgtype, field, key) for (topic, (msgtype, field)), key in
              zip(REQUIRED.items(), ("position_m", "speed_rad_per_s", "torque_n_m", "reference_m"))]
    optional = [("/eha/pressure_a", "pressure_a_pa"), ("/eha/pressure_b", "pressure_b_pa"),
                ("/load_sim/pressure_a", "load_sim_pressure_a_pa"),
                ("/load_sim/pressure_b", "load_sim_pressure_b_pa")]
    writer = Writer(path, version=9, storage_plugin=plugin)
    if compress:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode
        writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with writer:
        conns = {t: writer.add_connection(t, mt, typestore=store) for t, mt, _, _ in topics}
        conns[LOAD_FORCE_TOPIC] = writer.add_connection(LOAD_FORCE_TOPIC, WrenchStamped.__msgtype__,
                                                        typestore=store)
        if with_optional:
            for topic, _ in optional:
                conns[topic] = writer.add_connection(topic, FluidPressure.__msgtype__, typestore=store)
            for topic in ("/load_sim/position", "/load_sim/valve_command"):
                conns[topic] = writer.add_connection(topic, JointState.__msgtype__, typestore=store)
        cols = {k: np.asarray(v).tolist() for k, v in signals.items()}
        for k, t in enumerate(cols["t"]):
            ns = int(round(t * 1e9))
            header = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="eha")
            msgs = [(topic, joint(header, field, cols[key][k])) for topic, _, field, key in topics]
            msgs.append((LOAD_FORCE_TOPIC, WrenchStamped(header=header, wrench=Wrench(
                force=Vector3(x=cols["load_force_n"][k], y=0.0, z=0.0), torque=Vector3(x=0.0, y=0.0, z=0.0)))))
            if with_optional:
                msgs += [(topic, FluidPressure(header=header, fluid_pressure=cols[key][k], variance=0.0))
                         for topic, key in optional]
                msgs.append(("/load_sim/position", joint(header, "position", cols["load_sim_position_m"][k])))
                msgs.append(("/load_sim/valve_command", joint(header, "effort", cols["valve_command"][k])))
            for topic, msg in msgs:
                writer.write(conns[topic], ns, store.serialize_cdr(msg, msg.__msgtype__))
    if ground_truth is not None:
        (path / GROUND_TRUTH_FILE).write_text(json.dumps(ground_truth, indent=2) + "\n")
    return path


def read_ground_truth(path: str | Path) -> dict | None:
    f = Path(path) / GROUND_TRUTH_FILE
    return json.loads(f.read_text()) if f.is_file() else None
