"""rosbag2 recordings of the interface contract, read and written with ``rosbags``.

Reading pairs the four required topics by ``header.stamp`` (never by arrival)
and replays complete samples in the order they would have completed live (the
log time of their last-arriving part), dropping what a live detector drops:
incomplete, non-finite, duplicated or out-of-order samples.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@dataclass
class Samples:
    """Complete input samples in processing order (SI)."""

    stamp_s: np.ndarray
    torque_n_m: np.ndarray
    position_m: np.ndarray
    speed_rad_per_s: np.ndarray
    reference_m: np.ndarray
    dropped: int
    load_force_n: np.ndarray | None = None   # on the same stamps, NaN where absent


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_recording(path: str | Path) -> Samples:
    """Read and pair a contract recording; RecordingError (one line) if it cannot be."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if not path.is_dir():
        raise RecordingError(f"recording '{path}': no such directory")
    if not (path / "metadata.yaml").is_file():
        raise RecordingError(f"recording '{path}': no metadata.yaml (not a rosbag2 directory)")
    store = _typestore()
    per_topic: dict[str, dict[int, tuple[int, float]]] = {t: {} for t in REQUIRED}
    force: dict[int, float] = {}
    duplicates = 0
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
            for conn, log_ns, raw in reader.messages(connections=wanted):
                msg = store.deserialize_cdr(raw, conn.msgtype)
                stamp = _stamp_ns(msg.header)
                if conn.topic == LOAD_FORCE_TOPIC:
                    force.setdefault(stamp, float(msg.wrench.force.x))
                    continue
                values = getattr(msg, REQUIRED[conn.topic][1])
                value = float(values[0]) if len(values) else math.nan
                table = per_topic[conn.topic]
                if stamp in table:
                    duplicates += 1
                    continue
                table[stamp] = (log_ns, value)
    except RecordingError:
        raise
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise RecordingError(f"recording '{path}': cannot be read ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else 'corrupt'})") from None
    tables = list(per_topic.values())
    all_stamps = set().union(*tables)
    complete = set.intersection(*(set(t) for t in tables))
    dropped = duplicates + len(all_stamps) - len(complete)
    # live order: a sample completes when its last part arrives
    order = sorted(complete, key=lambda s: (max(t[s][0] for t in tables), s))
    rows, last = [], None
    for s in order:
        vals = [t[s][1] for t in tables]
        if (last is not None and s <= last) or not all(math.isfinite(v) for v in vals):
            dropped += 1
            continue
        last = s
        rows.append((s, *vals))
    arr = np.array(rows, dtype=float).reshape(-1, 5)
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    return Samples(stamp_s=stamps / 1e9, position_m=arr[:, 1], speed_rad_per_s=arr[:, 2],
                   torque_n_m=arr[:, 3], reference_m=arr[:, 4], dropped=dropped,
                   load_force_n=np.array([force.get(int(s), math.nan) for s in stamps]) if force else None)


def write_recording(path: str | Path, signals: dict[str, np.ndarray], storage: str = "mcap",
                    ground_truth: dict | None = None, with_optional: bool = True) -> Path:
    """Write bench ``signals`` (``bench.simulate.SIGNALS``) as a contract recording.

    Refuses to touch an existing path. ``ground_truth`` is stored beside the
    storage file as ``ground_truth.json`` (rosbag2 readers ignore extra files).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = Path(path)
    if path.exists():
        raise RecordingError(f"recording '{path}': already exists, not overwritten")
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
    with Writer(path, version=9, storage_plugin=plugin) as writer:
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
