"""``eha-fdd replay BAG --annotate OUT_BAG``: the recording copied message for message, plus the
detector's outputs on the topics and types the live detector and evaluator publish, so a
recording can be opened in Foxglove (``config/foxglove_layout.json``) or played with its verdict.

Each output is written at the log time of the input message that completed its sample (the
moment the live detector would have published it) and carries that sample's ``header.stamp``;
for a bench recording log time and stamp are the same.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from .. import contract
from ..core.params import DetectionParams
from .progress import bar
from .recordings import (GROUND_TRUTH_FILE, LOAD_FORCE_TOPIC, REQUIRED, RecordingError, Samples, header_stamp_ns,
                         _typestore, check_bag_dir, unreadable)

# topic -> type, as the live detector and evaluator publish them
OUTPUTS = {t.path: t.msgtype for t in contract.REPLAY_OUTPUTS}
# used instead when the recording already holds the live outputs, so both can be compared
REPLAY_PREFIX = "/replay"


def check_target(path: str | Path) -> Path:
    """OUT_BAG, if it can be created; RecordingError naming it otherwise (never overwritten)."""
    path = Path(path)
    if path.exists():
        raise RecordingError(f"recording '{path}': already exists, not overwritten")
    if not path.parent.is_dir():
        raise RecordingError(f"recording '{path}': parent directory does not exist")
    return path


def write_annotated(bag: str | Path, out_bag: str | Path, s: Samples, out: dict, status_period_s: float,
                    indicator_decimation: int = 1, frame_id: str = contract.FRAME_ID) -> str:
    """Copy ``bag`` to ``out_bag`` (MCAP, which Foxglove opens) with the replay ``out``
    (``Detector.run`` over ``s``) added; ``/eha_fdd/jam`` on its first sample, on every change
    and every ``status_period_s`` of stamps, ``/eha_fdd/indicators`` on every
    ``indicator_decimation``-th sample, as the evaluator does; ``/eha_fdd/disturbance`` in the layout
    ``frame_id`` names (``contract.DISTURBANCE_LAYOUTS``: the replayed method's). Returns the output prefix.
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    src, dst = check_bag_dir(bag), check_target(out_bag)
    store = _typestore()
    T = store.types
    Header, Time, Vector3 = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"], T["geometry_msgs/msg/Vector3"]
    Wrench, WrenchStamped = T["geometry_msgs/msg/Wrench"], T["geometry_msgs/msg/WrenchStamped"]
    Vector3Stamped, Bool = T["geometry_msgs/msg/Vector3Stamped"], T["std_msgs/msg/Bool"]
    row = {int(ns): k for k, ns in enumerate(s.stamp_ns.tolist())}
    carried = [name for _, name, _, _ in contract.DISTURBANCE_LAYOUTS[frame_id]]   # the disturbance message's
    cols = {name: out[name].tolist()
            for name in (*carried, "variance_n2_per_s2", "error_mean_m", "flow_rms_m_per_s", "jam")}
    period_ns = int(round(status_period_s * 1e9))
    bit = {topic: 1 << i for i, topic in enumerate(REQUIRED)}
    parts: dict[int, int] = {}   # stamp -> topics seen (bit mask)
    last_jam = [None, None]      # value, stamp of the last /eha_fdd/jam

    def outputs(k: int, stamp: int):
        header = Header(stamp=Time(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000),
                        frame_id=frame_id)
        v = [cols[name][k] for name in carried]
        yield "disturbance", WrenchStamped(header=header, wrench=Wrench(force=Vector3(x=v[0], y=v[1], z=v[2]),
                                                                        torque=Vector3(x=v[3], y=v[4], z=v[5])))
        if k % indicator_decimation == 0:
            yield "indicators", Vector3Stamped(header=header, vector=Vector3(
                x=cols["variance_n2_per_s2"][k], y=cols["error_mean_m"][k], z=cols["flow_rms_m_per_s"][k]))
        jam = bool(cols["jam"][k])
        if last_jam[0] is None or jam != last_jam[0] or stamp - last_jam[1] >= period_ns:
            last_jam[:] = jam, stamp
            yield "jam", Bool(data=jam)

    try:
        with Reader(src) as reader, Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns = {}
            for c in reader.connections:
                conns[c.id] = writer.add_connection(
                    c.topic, c.msgtype, typestore=store, msgdef=(c.msgdef.data or None) if c.digest else None,
                    rihs01=c.digest or None, serialization_format=c.ext.serialization_format,
                    offered_qos_profiles=c.ext.offered_qos_profiles)
            prefix = REPLAY_PREFIX if any(c.topic in OUTPUTS for c in reader.connections) else ""
            added = {t.rsplit("/", 1)[1]: writer.add_connection(prefix + t, mt, typestore=store)
                     for t, mt in OUTPUTS.items()}
            for c, log_ns, raw in bar(reader.messages(), total=reader.message_count, desc=f"annotate {dst.name}",
                                      unit="msg"):
                writer.write(conns[c.id], log_ns, raw)
                if c.topic not in bit or c.msgtype != REQUIRED[c.topic][0]:
                    continue
                stamp = header_stamp_ns(store.deserialize_cdr(raw, c.msgtype).header)
                seen = parts.get(stamp, 0) | bit[c.topic]
                parts[stamp] = seen
                k = row.pop(stamp, None) if seen == (1 << len(REQUIRED)) - 1 else None
                if k is not None:   # this message completed a sample the detector processed
                    for name, msg in outputs(k, stamp):
                        writer.write(added[name], log_ns, store.serialize_cdr(msg, msg.__msgtype__))
    except RecordingError:
        raise
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise unreadable(src, exc) from None
    if row:
        raise RecordingError(f"recording '{src}': {len(row)} processed samples not found again while copying")
    if (src / GROUND_TRUTH_FILE).is_file():
        shutil.copyfile(src / GROUND_TRUTH_FILE, dst / GROUND_TRUTH_FILE)
    return prefix


LAYOUT_FILE = Path(__file__).resolve().parents[2] / "config" / "foxglove_layout.json"


def foxglove_layout(detection: DetectionParams | None = None) -> dict:
    """A Foxglove Studio layout (Layouts > Import from file) of the inputs and outputs: one Plot
    panel each for position/reference, disturbance/load cell, rate, both methods' indicators, jam flag.
    Time axis: receive (log) time, which an annotated bench recording keeps equal to the stamps.
    """
    from ..core.pipeline import METHOD_INPUTS

    d = detection or DetectionParams()
    # the fields of the layout the detector sends under the method (DISTURBANCE_LAYOUTS)
    fields = contract.DISTURBANCE_LAYOUTS[contract.disturbance_layout(METHOD_INPUTS[d.method])]

    def carries(name: str) -> str | None:   # the message path of an estimate in the disturbance message
        field = next((f for f, n, _, _ in fields if n == name), None)
        return field and contract.DISTURBANCE.path + "." + field

    plots = [
        ("EHA position and reference [m]", [("/eha/position_reference.position[0]", "reference"),
                                            ("/eha/position.position[0]", "position")]),
        ("disturbance estimate and load cell [N]", [("/eha_fdd/disturbance.wrench.force.x", "estimate"),
                                                    (f"{LOAD_FORCE_TOPIC}.wrench.force.x", "load cell")]),
        ("disturbance rate [N/s]", [(carries("rate_n_per_s"), "rate")]),
        (f"variance of the rate [(N/s)^2], threshold {d.variance_threshold_n2_per_s2:.3g} by default",
         [("/eha_fdd/indicators.vector.x", "variance")]),
        (f"moving average abs(reference - position) [m], threshold {d.error_threshold_m:.3g} by default",
         [("/eha_fdd/indicators.vector.y", "mean abs(e)"), (carries("abs_error_m"), "abs(e)")]),
        (f"stall travel [m], threshold {d.stall_travel_threshold_m:.3g} by default",
         [(carries("stall_travel_m"), "travel")]),
        (f"stall push [N], threshold {d.stall_push_threshold_n:.3g} by default",
         [(carries("stall_push_n"), "push")]),
        ("scaled demand push [scales] (its CUSUM: method cusum, scaled, stall_or_scaled)",
         [(carries("demand_push_scaled"), "scaled push")]),
        ("jam flag", [("/eha_fdd/jam.data", "jam")]),
    ]
    # only what the layout carries: under method stall_or_scaled force.z is the scaled push, not |e|
    plots = [(title, kept) for title, paths in plots if (kept := [(v, label) for v, label in paths if v])]
    config = {f"Plot!eha{i}": {"foxglovePanelTitle": title,
                               "paths": [{"value": v, "label": label, "enabled": True, "timestampMethod": "receiveTime"}
                                         for v, label in paths],
                               "showLegend": True, "isSynced": True, "xAxisVal": "timestamp"}
              for i, (title, paths) in enumerate(plots)}
    ids = list(config)

    def split(items):  # Foxglove's mosaic: nested binary splits, equal heights
        if len(items) == 1:
            return items[0]
        half = len(items) // 2
        return {"first": split(items[:half]), "second": split(items[half:]), "direction": "column",
                "splitPercentage": 100.0 * half / len(items)}

    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1.0},
            "layout": split(ids)}


def layout_text() -> str:
    return json.dumps(foxglove_layout(), indent=2) + "\n"


if __name__ == "__main__":   # regenerate config/foxglove_layout.json
    LAYOUT_FILE.write_text(layout_text())
