"""Bad recordings through ``eha-fdd replay BAG --json`` (the command's ``main``, in this process:
a subprocess per bag would cost seconds of imports each; test_cli.py runs the installed script).

Each either gives exit status != 0 with one line on stderr naming the file or topic (an escaping
exception fails the test, so no traceback), or is processed with the contract's one JSON object.
The bad bags are made in tmp_path from 3 s of the free reference recording
(bags/case9-counterpart, 14 kN, motion from stamp 20 s) with plain ``rosbags``.
"""
from __future__ import annotations

import contextlib
import io
import math
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from conftest import dds_domain

from eha_fdd import contract
from eha_fdd.app.cli import main
from eha_fdd.core.pairing import StampPairer
from eha_fdd.io.recordings import REQUIRED, read_recording, write_recording
from test_cli import REPO, assert_one_line_error, verdict

STORE = get_typestore(Stores.ROS2_JAZZY)
FREE_BAG = REPO / "bags" / "case9-counterpart"
START_NS, END_NS = 19_500_000_000, 22_500_000_000   # 3000 samples around the motion start


def _signals(step: int = 1) -> dict:
    """The 3 s slice as write_recording's signals, every ``step``-th sample."""
    s = read_recording(FREE_BAG)
    keep = np.flatnonzero((s.stamp_ns >= START_NS) & (s.stamp_ns < END_NS))[::step]
    return dict(t=s.stamp_s[keep], position_m=s.position_m[keep], speed_rad_per_s=s.speed_rad_per_s[keep],
                torque_n_m=s.torque_n_m[keep], reference_m=s.reference_m[keep], load_force_n=s.load_force_n[keep])


def _two_khz(sig: dict) -> dict:
    """Each sample twice, 0.5 ms apart: a recording at 2 kHz of the same signals."""
    out = {k: np.repeat(v, 2) for k, v in sig.items()}
    out["t"] = out["t"] + np.tile([0.0, 0.5e-3], len(sig["t"]))
    return out


def _rewrite(src: Path, dst: Path, change=None, extra: dict | None = None,
             storage=StoragePlugin.MCAP) -> Path:
    """Copy a recording message by message; ``change(topic, msgtype, msg)`` returns a list of
    (topic, msgtype, msg) to write instead (empty: drop it); ``extra``: topic -> msgtype declared.
    """
    types = {}
    records = []
    with Reader(src) as reader:
        for conn, log_ns, raw in reader.messages():
            msg = STORE.deserialize_cdr(raw, conn.msgtype)
            for topic, msgtype, new in (change(conn.topic, conn.msgtype, msg) if change
                                        else [(conn.topic, conn.msgtype, msg)]):
                types.setdefault(topic, msgtype)
                records.append((topic, log_ns, msgtype, new))
    types.update(extra or {})
    with Writer(dst, version=9, storage_plugin=storage) as w:
        conns = {t: w.add_connection(t, mt, typestore=STORE) for t, mt in types.items()}
        for topic, log_ns, msgtype, msg in records:
            w.write(conns[topic], log_ns, STORE.serialize_cdr(msg, msgtype))
    return dst


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _with_stamp(msg, ns: int):
    msg.header.stamp = STORE.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return msg


def _garble(data: bytes, start: int, n: int = 64) -> bytes:
    rng = np.random.default_rng(start)
    return data[:start] + rng.integers(0, 256, n, dtype=np.uint8).tobytes() + data[start + n:]


IMPLAUSIBLE_EVERY = 100      # every 100th sample: position 5 m (beyond the 200 mm stroke)
JUMP_BACK_AT = 21_000_000_000   # from here on the stamps restart 2 s earlier (a rig clock restart)


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """Each case's name -> (bag path, completed replay)."""
    work = tmp_path_factory.mktemp("bad-input")
    sig = _signals()
    good = write_recording(work / "good", sig, with_optional=False)
    sql = write_recording(work / "good-sqlite", sig, storage="sqlite3", with_optional=False)
    zst = write_recording(work / "good-sqlite-zstd", sig, storage="sqlite3", with_optional=False, compress=True)
    bags = {"good": good, "good-sqlite-zstd": zst, "missing-dir": work / "no-such-bag"}

    bags["no-metadata"] = work / "no-metadata"
    shutil.copytree(good, bags["no-metadata"])
    (bags["no-metadata"] / "metadata.yaml").unlink()

    bags["missing-topic"] = _rewrite(good, work / "missing-topic", lambda t, mt, m: [] if t == "/eha/motor_speed"
                                     else [(t, mt, m)])

    def as_float64(topic, msgtype, msg):
        if topic == "/eha/torque_command":
            return [(topic, "std_msgs/msg/Float64", STORE.types["std_msgs/msg/Float64"](data=float(msg.effort[0])))]
        return [(topic, msgtype, msg)]
    bags["wrong-type"] = _rewrite(good, work / "wrong-type", as_float64)

    bags["truncated-mcap"] = work / "truncated-mcap"
    shutil.copytree(good, bags["truncated-mcap"])
    (f,) = bags["truncated-mcap"].glob("*.mcap")
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])

    bags["corrupt-sqlite3"] = work / "corrupt-sqlite3"
    shutil.copytree(sql, bags["corrupt-sqlite3"])
    (f,) = bags["corrupt-sqlite3"].glob("*.db3")
    data = f.read_bytes()
    f.write_bytes(_garble(data, len(data) // 3, len(data) // 3))

    for name, cut in (("truncated-sqlite3-zstd", lambda d: d[:len(d) // 2]),      # within its frame
                      ("not-zstd-sqlite3-zstd", lambda d: b"not zstd" + d[8:])):   # its magic number
        bags[name] = work / name
        shutil.copytree(zst, bags[name])
        (f,) = bags[name].glob("*.db3.zstd")
        f.write_bytes(cut(f.read_bytes()))

    bags["empty"] = _rewrite(good, work / "empty", lambda t, mt, m: [],
                             extra={t: mt for t, (mt, _) in REQUIRED.items()})

    string_type = "std_msgs/msg/String"

    def with_chatter(topic, msgtype, msg):
        out = [(topic, msgtype, msg)]
        if topic == "/eha/position":   # an unrelated topic, and a contract-looking one of another type
            out += [("/chatter", string_type, STORE.types[string_type](data="hello")),
                    ("/eha/position_raw", "std_msgs/msg/Float64", STORE.types["std_msgs/msg/Float64"](data=1.0))]
        return out
    bags["extra-topics"] = _rewrite(good, work / "extra-topics", with_chatter)

    bags["500hz"] = write_recording(work / "500hz", _signals(step=2), with_optional=False)
    bags["2khz"] = write_recording(work / "2khz", _two_khz(sig), with_optional=False)

    def implausible(topic, msgtype, msg):
        if topic == "/eha/position" and (_stamp(msg) // 1_000_000) % IMPLAUSIBLE_EVERY == 0:
            msg.position = np.array([5.0])
        return [(topic, msgtype, msg)]
    bags["implausible"] = _rewrite(good, work / "implausible", implausible)

    def jump_back(topic, msgtype, msg):
        ns = _stamp(msg)
        return [(topic, msgtype, _with_stamp(msg, ns - 2_000_000_000) if ns >= JUMP_BACK_AT else msg)]
    bags["stamp-jump-back"] = _rewrite(good, work / "stamp-jump-back", jump_back)

    return {name: (path, _replay(path)) for name, path in bags.items()}


def _replay(path: Path) -> subprocess.CompletedProcess:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["replay", str(path), "--json"])
    return subprocess.CompletedProcess(["eha-fdd", "replay", str(path), "--json"], code, out.getvalue(),
                                       err.getvalue())


@pytest.mark.parametrize("name, needle", [
    ("missing-dir", "no such directory"),
    ("no-metadata", "metadata.yaml"),
    ("missing-topic", "'/eha/motor_speed' missing"),
    ("wrong-type", "'/eha/torque_command' has type std_msgs/msg/Float64"),
    ("truncated-mcap", "cannot be read"),
    ("corrupt-sqlite3", "cannot be read"),
    ("truncated-sqlite3-zstd", "cannot be read (EOFError"),
    ("not-zstd-sqlite3-zstd", "cannot be read (ZstdError"),
    ("empty", "no complete input sample"),
    ("500hz", "sampled at 500 Hz"),
    ("2khz", "sampled at 2000 Hz"),
])
def test_bad_recording_is_a_one_line_error_naming_it(cases, name, needle):
    path, proc = cases[name]
    line = assert_one_line_error(proc, str(path), needle)
    if name in ("500hz", "2khz"):
        assert "/eha/torque_command" in line and "1000 Hz" in line   # the first input in the contract's order


def test_reference_slice_is_free_and_complete(cases):
    v = verdict(cases["good"][1])
    assert v == {"jam": False, "jam_stamp": None, "samples": 3000, "dropped": 0, "duration_s": 3.0}


def test_file_compressed_sqlite3_is_read_and_leaves_no_temporary_file(cases, tmp_path, monkeypatch):
    """The whole-file zstd SQLite3 copy gives the MCAP original's verdict; decompressed under the
    temporary directory, nothing of it stays there, read or refused.
    """
    assert verdict(cases["good-sqlite-zstd"][1]) == verdict(cases["good"][1])
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    for name in ("good-sqlite-zstd", "truncated-sqlite3-zstd", "not-zstd-sqlite3-zstd"):
        assert (_replay(cases[name][0]).returncode == 0) == (name == "good-sqlite-zstd")
    assert list(tmp_path.iterdir()) == []


def test_extra_unrelated_topics_are_ignored(cases):
    assert verdict(cases["extra-topics"][1]) == verdict(cases["good"][1])


def test_implausible_samples_are_dropped_and_counted(cases):
    v = verdict(cases["implausible"][1])
    n_bad = math.ceil((END_NS - START_NS) / 1_000_000 / IMPLAUSIBLE_EVERY)
    assert v["dropped"] == n_bad and v["samples"] == 3000 - n_bad
    assert v["jam"] is False


def test_stamp_jump_back_restarts_instead_of_dropping_the_rest(cases):
    """The stamps after the jump repeat 19.0-20.5 s: processed as a restart, not as 1500 late samples."""
    v = verdict(cases["stamp-jump-back"][1])
    assert v["samples"] == 3000 and v["dropped"] == 0 and v["jam"] is False


# ----------------------------------------------------------------------------- parameters
BAD_START_PARAMS = {  # id -> (ros__parameters body, what the one-line message must name)
    "unknown-key": ({"service": {"stale_timeout": 0.5}}, "service.stale_timeout"),
    "wrong-type": ({"detection": {"error_window": "200"}}, "detection.error_window"),
    "zero-window": ({"detection": {"error_window": 0}}, "detection.error_window"),
    "negative-window": ({"detection": {"flow_window": -1}}, "detection.flow_window"),
    "zero-threshold": ({"detection": {"variance_threshold_n2_per_s2": 0.0}}, "detection.variance_threshold_n2_per_s2"),
    "negative-threshold": ({"detection": {"error_threshold_m": -1e-4}}, "detection.error_threshold_m"),
    "zero-plausibility": ({"plausibility": {"speed_limit_rad_per_s": 0.0}}, "plausibility.speed_limit_rad_per_s"),
    "unstable-pole": ({"observer": {"augmented_poles_re": [20.0, -400.0, -400.0, -100.0, -60.0]}},
                      "observer.augmented_poles_re"),
    "repeated-poles": ({"observer": {"augmented_poles_re": [-100.0] * 5, "augmented_poles_im": [0.0] * 5}},
                       "observer.augmented_poles_re"),
    "model-off-bench": ({"eha": {"mass_kg": 1e-6}}, "observer.augmented_poles_re"),
}


@pytest.fixture(scope="module")
def bad_params_files(tmp_path_factory):
    work = tmp_path_factory.mktemp("bad-params")
    files = {}
    for name, (body, _) in BAD_START_PARAMS.items():
        files[name] = work / f"{name}.yaml"
        files[name].write_text(yaml.safe_dump({"/**": {"ros__parameters": body}}))
    return files


@pytest.mark.parametrize("name", list(BAD_START_PARAMS))
def test_bad_parameter_file_is_refused_at_start_naming_the_parameter(cases, bad_params_files, name):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["replay", str(cases["good"][0]), "--json", "--params-file", str(bad_params_files[name])])
    assert_one_line_error(subprocess.CompletedProcess([], code, out.getvalue(), err.getvalue()),
                          BAD_START_PARAMS[name][1])


NODE_START = {"detector": ("unknown-key", "repeated-poles", "model-off-bench"), "evaluator": ("zero-window",)}


def test_nodes_refuse_bad_parameters_at_start(bad_params_files, tmp_path, monkeypatch):
    """A node given a bad parameter file exits 2 with the same one line (unknown keys included,
    which rclpy itself would ignore), also in the section of its own namespace.
    """
    pytest.importorskip("rclpy")
    from eha_fdd.ros.run import node_command

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(dds_domain(63)))
    own = tmp_path / "left.yaml"
    own.write_text(yaml.safe_dump({"/left/detector": {"ros__parameters": BAD_START_PARAMS["unknown-key"][0]}}))
    starts = {(node, name): (bad_params_files[name], None) for node, names in NODE_START.items() for name in names}
    starts[("detector", "unknown-key in /left/detector")] = (own, "/left")
    procs = {key: subprocess.Popen(node_command(key[0], path, {}, namespace), text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for key, (path, namespace) in starts.items()}
    for (node, name), p in procs.items():
        out, err = p.communicate(timeout=60)
        needle = BAD_START_PARAMS[name.split()[0]][1]
        assert_one_line_error(subprocess.CompletedProcess(p.args, p.returncode, out, err), needle)


@pytest.fixture
def live_node(monkeypatch):
    """Build a node in this process (no spinning: set_parameters runs the node's callback directly)."""
    rclpy = pytest.importorskip("rclpy")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(dds_domain(63)))
    rclpy.init()
    made = []

    def make(cls):
        made.append(cls())
        return made[-1]
    yield make
    for node in made:
        node.destroy_node()
    rclpy.shutdown()


def test_detector_keeps_its_observer_when_an_update_is_rejected(live_node):
    from rclpy.parameter import Parameter

    from eha_fdd.ros.detector import DetectorNode

    node = live_node(DetectorNode)
    old = node.detector
    res = node.set_parameters_atomically([Parameter("observer.augmented_poles_re", value=[-100.0] * 5),
                                          Parameter("observer.augmented_poles_im", value=[0.0] * 5)])
    assert not res.successful and "observer.augmented_poles_re" in res.reason and "\n" not in res.reason
    assert node.detector is old
    assert list(node.get_parameter("observer.augmented_poles_re").value) == [-30.0, -400.0, -400.0, -100.0, -60.0]
    assert node.params.values["observer"].augmented_poles_im == [0.0, 1646.9, -1646.9, 0.0, 0.0]
    res = node.set_parameters([Parameter("service.max_gap_s", value=1.0)])[0]   # not mutable at run time
    assert not res.successful and "restart the node" in res.reason
    assert node.get_parameter("service.max_gap_s").value == 0.05
    res = node.set_parameters([Parameter("eha.mass_kg", value=10.0)])[0]        # a valid update is applied
    assert res.successful and node.detector is not old and node.params.values["eha"].mass_kg == 10.0


def test_evaluator_keeps_its_windows_when_an_update_is_rejected(live_node):
    from rclpy.parameter import Parameter

    from eha_fdd.ros.evaluator import EvaluatorNode

    node = live_node(EvaluatorNode)
    window = node.evaluator.variance
    threshold = "detection.variance_threshold_n2_per_s2"
    for name, bad, reason in (("detection.variance_window", 0, "detection.variance_window"),
                              (threshold, -1.0, threshold),
                              ("detection.variance_window", 3.5, "expected 'Type.INTEGER'")):   # rclpy's own check
        res = node.set_parameters([Parameter(name, value=bad)])[0]
        assert not res.successful and reason in res.reason
    assert node.evaluator.variance is window and node.params.values["detection"].variance_window == 200
    assert node.params.values["detection"].variance_threshold_n2_per_s2 == 5.6e8


@pytest.fixture(scope="module")
def cusum_jam():
    """2.5 s of Table 5.1 case 5 around its lock (stamp 19.7 s) and the offline cusum run over it."""
    from dataclasses import replace

    from eha_fdd.bench.scenarios import table_case, with_
    from eha_fdd.bench.simulate import simulate
    from eha_fdd.core.params import DetectorParams
    from eha_fdd.core.pipeline import Detector

    sig = simulate(with_(table_case(5), start_s=19.0, end_s=21.5))
    params = DetectorParams()
    params = replace(params, detection=replace(params.detection, method="cusum"))
    stamps = np.round(sig["t"] * 1e9).astype(np.int64)
    out = Detector(params).run(sig["torque_n_m"], sig["position_m"], sig["speed_rad_per_s"], sig["reference_m"],
                               stamps_ns=stamps)
    assert out["jam_index"] > 0
    return stamps, out


def _feed(node, stamps, out, frame_id: str) -> None:
    """The offline run's residuals as the detector sends them (its encoder) in layout ``frame_id``, into
    the evaluator's own raw callback.
    """
    from eha_fdd.io.cdr import encode_wrench_stamped

    names = [name for _, name, _, _ in contract.DISTURBANCE_LAYOUTS.get(frame_id, contract.DISTURBANCE_FIELDS)]
    callback = next(s.callback for s in node.subscriptions if s.topic_name.endswith(contract.DISTURBANCE.name))
    for k, stamp in enumerate(stamps.tolist()):
        callback(encode_wrench_stamped(stamp, frame_id, [float(out[name][k]) for name in names]))


def test_evaluator_runs_cusum_from_the_layout_the_detector_states(live_node, cusum_jam):
    """Method cusum live: the demand push comes in torque.z of layout 'eha/demand_push_scaled', the long
    demand push in its torque.y, the short one in its torque.x and the scaled one in its force.z, and
    the node raises the flag at the offline run's sample with the same four CUSUMs. A layout without the method's input
    (the stall push in torque.z, 'eha') or one it does not know is refused: ERROR naming what is missing,
    no flag, every message counted, never a decision from the wrong quantity.
    """
    from rclpy.parameter import Parameter

    from eha_fdd.ros.evaluator import EvaluatorNode

    stamps, out = cusum_jam
    node = live_node(EvaluatorNode)
    assert node.set_parameters([Parameter("detection.method", value="cusum")])[0].successful
    frame = contract.disturbance_layout(("demand_push_n", "demand_push_long_n", "demand_push_short_n",
                                         "demand_push_scaled"))
    assert frame == "eha/demand_push_scaled"
    _feed(node, stamps, out, frame)
    assert node.jam_stamp == stamps[out["jam_index"]] and node.problem == "" and node.refused == 0
    for g in ("cusum_n_s", "cusum_long_n_s", "cusum_short_n_s", "cusum_scaled_s"):
        assert getattr(node.last, g) == pytest.approx(out[g][-1], rel=1e-12), g
        assert out[g].max() > 0.0, g                  # not trivial: each CUSUM has evidence to carry
    # not the same quantity in two fields: the pushes differ
    assert np.abs(out["demand_push_short_n"] - out["demand_push_n"]).max() > 100.0
    assert _status_of(node)[0] == "ERROR JAM"
    if node.pub_jam_status is not None:   # JamStatus: all four CUSUMs, thresholds, the largest g/h
        sent = []
        node.pub_jam_status.publish = sent.append
        node._publish_jam_status(stale=False, suspect=False)
        d = node.params.values["detection"]
        names = ["cusum_n_s", "cusum_long_n_s", "cusum_short_n_s", "cusum_scaled_s"]
        taus = [d.cusum_threshold_n_s, d.cusum_long_threshold_n_s, d.cusum_short_threshold_n_s,
                d.cusum_scaled_threshold_s]
        assert list(sent[-1].indicator_names) == names and list(sent[-1].thresholds) == taus
        assert list(sent[-1].indicators) == [getattr(node.last, g) for g in names]
        assert sent[-1].margin == max(getattr(node.last, g) / h for g, h in zip(names, taus)) >= 1.0

    node.evaluator.latch.reset()
    node.jam_stamp = None
    for wrong, needle in ((contract.FRAME_ID, "method 'cusum' needs demand_push_n, demand_push_long_n, "
                                              "demand_push_short_n, demand_push_scaled; the detector sends "
                                              "layout 'eha'"),
                          ("base_link", "no disturbance layout of that name"),
                          ("eha/demand_push", "no disturbance layout of that name")):   # session 7's, |e| in force.z
        before = node.refused
        _feed(node, stamps + 10**10 * (1 + before), out, wrong)   # later stamps: none is late
        assert node.refused - before == len(stamps) and not node.evaluator.latch.jam and node.jam_stamp is None
        status = _status_of(node)
        assert status[0].startswith("ERROR no decision: ") and needle in status[0] and "\n" not in status[0]
        assert status[1]["refused (layout)"] == str(node.refused) and status[1]["jam"] == "False"
    # a method whose inputs the layout carries decides on it: stall on 'eha', the stall travel and push
    assert node.set_parameters([Parameter("detection.method", value="stall")])[0].successful
    _feed(node, stamps + 10**11, out, contract.FRAME_ID)
    assert node.problem == "" and node.samples > len(stamps)


def test_detector_sends_the_layout_of_its_method(live_node, cusum_jam):
    """Set to cusum (at run time), the detector sends the short demand push, the long one and the
    demand push in torque.x, torque.y and torque.z under frame_id 'eha/demand_push_scaled', the values of
    the offline run bit for bit; back to stall, the flow mismatch, the stall travel and push under 'eha'.
    """
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.parameter import Parameter

    from eha_fdd.bench.scenarios import table_case, with_
    from eha_fdd.bench.simulate import simulate
    from eha_fdd.ros.common import SENSOR_QOS
    from eha_fdd.ros.detector import DetectorNode

    stamps, out = cusum_jam
    sig = simulate(with_(table_case(5), start_s=19.0, end_s=21.5))
    node = live_node(DetectorNode)
    listener = rclpy.create_node("disturbance_listener")
    got = {}
    listener.create_subscription(WrenchStamped, contract.DISTURBANCE.name, lambda m: got.setdefault(
        (m.header.frame_id, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
        (m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z)), SENSOR_QOS)
    send = _sender(node)
    columns = {"eha/torque_command": "torque_n_m", "eha/position": "position_m",
               "eha/motor_speed": "speed_rad_per_s", "eha/position_reference": "reference_m"}
    try:
        deadline = time.monotonic() + 20.0
        while node.pub_dist.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(listener, timeout_sec=0.05)
        for method, frame, names, offset in (
                ("cusum", "eha/demand_push_scaled", ("demand_push_short_n", "demand_push_long_n", "demand_push_n"), 0),
                ("stall", "eha", ("flow_mismatch_m_per_s", "stall_travel_m", "stall_push_n"), 10**10)):
            assert node.set_parameters([Parameter("detection.method", value=method)])[0].successful
            for k, stamp in enumerate(stamps.tolist()):
                for topic in INPUTS:
                    send(stamp + offset, topic, float(sig[columns[topic]][k]))
                for _ in range(2):   # take it as it comes: the listener's queue holds only so many
                    rclpy.spin_once(listener, timeout_sec=0.0)
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                rclpy.spin_once(listener, timeout_sec=0.05)
            mine = {stamp - offset: z for (f, stamp), z in got.items() if f == frame and stamp >= offset}
            assert len(mine) >= 0.9 * len(stamps), (method, len(mine))   # best effort: a few may be lost
            k = np.searchsorted(stamps, list(mine))
            assert np.array_equal(np.array(list(mine.values())), np.column_stack([out[n][k] for n in names])), method
    finally:
        listener.destroy_node()


def _status_of(node) -> tuple[str, dict]:
    """The node's own status (``_status``) as a listener receives it: ('LEVEL message', values)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    levels = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
    listener = rclpy.create_node("diagnostics_listener")
    got = []
    listener.create_subscription(DiagnosticArray, "/diagnostics", lambda m: got.extend(m.status), 10)
    try:
        deadline = time.monotonic() + 20.0
        while node.pub_diag.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(listener, timeout_sec=0.05)
        node._status()
        while not got and time.monotonic() < deadline:
            rclpy.spin_once(listener, timeout_sec=0.05)
    finally:
        listener.destroy_node()
    assert got, "no status received"
    level = got[0].level[0] if isinstance(got[0].level, bytes) else got[0].level
    return f"{levels[level]} {got[0].message}", {kv.key: kv.value for kv in got[0].values}


# ----------------------------------------------------------------------------- samples
# input topic -> its JointState field, in the contract's sample order
INPUTS = {topic.name: topic.field for topic in contract.INPUTS}


def _sender(node):
    """send(stamp_ns, topic, value or None for an empty array) through the node's own (raw) callbacks."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from eha_fdd.ros.common import set_stamp

    callbacks = {s.topic_name.lstrip("/"): s.callback for s in node.subscriptions}

    def send(stamp_ns: int, topic: str, value: float | None) -> None:
        msg = JointState(name=["eha"])
        set_stamp(msg.header, stamp_ns)
        if value is not None:
            setattr(msg, INPUTS[topic], [value])
        callbacks[topic](serialize_message(msg))
    return send


def test_detector_node_drops_bad_samples_and_counts_them(live_node):
    """The live callbacks (called directly): NaN or inf in any field, an empty array, a value beyond
    its plausibility bound, a duplicate and an out-of-order part are dropped and counted; the good
    samples around them pass, and a stamp jump back restarts pairing instead of dropping the rest.
    """
    from eha_fdd.ros.detector import DetectorNode

    node = live_node(DetectorNode)
    good = {"eha/torque_command": 1.0, "eha/position": 0.1, "eha/motor_speed": 2.0, "eha/position_reference": 0.1}
    sender = _sender(node)

    def send(k, topic, value=None, empty=False):
        sender(20 * 10**9 + k * 10**6, topic, None if empty else good[topic] if value is None else value)

    bad = {3: ("eha/position", math.nan), 4: ("eha/motor_speed", math.inf), 5: ("eha/torque_command", -math.inf),
           6: ("eha/position_reference", None), 7: ("eha/position", 0.5), 8: ("eha/motor_speed", -2000.0),
           9: ("eha/torque_command", 150.0)}
    for k in range(12):
        for topic in INPUTS:
            fault = bad.get(k)
            if fault and fault[0] == topic:
                send(k, topic, fault[1], empty=fault[1] is None)
            else:
                send(k, topic)
    send(11, "eha/position")          # a duplicate of a released sample's part
    send(10, "eha/motor_speed")       # out of order, 1 ms back: late
    p = node.pairer
    assert (p.released, p.dropped, p.implausible) == (12 - len(bad), len(bad) + 2, 3)
    for topic in INPUTS:              # the rig restarts its clock 10 s earlier
        send(-10_000, topic)
    assert (p.released, p.restarts) == (12 - len(bad) + 1, 1)


def test_pairer_tells_a_restart_from_a_late_part():
    pairer = StampPairer(2, 5_000_000, 100, (1.0, 1.0), restart_ns=50_000_000)
    for k in range(100):
        pairer.add(k * 10**6, 0, 0.5)
        pairer.add(k * 10**6, 1, 0.5)
    assert pairer.add(60 * 10**6, 0, 0.5) == [] and pairer.dropped == 1     # 39 ms back: late
    assert pairer.add(10 * 10**6, 0, 0.5) == [] and pairer.restarts == 1    # 89 ms back: a new time base
    assert pairer.add(10 * 10**6, 1, 0.5) == [(10 * 10**6, [0.5, 0.5])]


def test_detector_node_warns_on_input_at_another_rate(live_node):
    """Live, a 500 Hz rig cannot be refused like a recording: /diagnostics says WARN with the step."""
    from eha_fdd.ros.detector import DetectorNode

    node = live_node(DetectorNode)
    send = _sender(node)
    for k in range(200):
        for topic in INPUTS:
            send(20 * 10**9 + k * 2 * 10**6, topic, 0.1)
    # the status of the 200 samples above
    assert _status_of(node)[0] == "WARN input stamps every 2 ms, the observers are discretised for 1 ms"
