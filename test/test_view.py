"""Seeing what the detector sees: parameter reference, replay report, annotated bag, progress bars,
Foxglove live view. The CLI is run as a user would (subprocess), on the reference recordings.
"""
from __future__ import annotations

import re
import json
import signal
import subprocess
from pathlib import Path

import pytest

from eha_fdd import contract
from eha_fdd.bench.params import BenchParams, LiveBenchParams, ScenarioParams
from eha_fdd.core.params import DetectorParams
from eha_fdd.core.spec import iter_fields

from test_cli import REPO, run, verdict

BAGS = REPO / "bags"
PARAMETERS_MD = REPO / "docs" / "parameters.md"


# ------------------------------------------------------------------ parameter reference
def test_parameter_reference_is_in_sync_with_the_declarations(tmp_path):
    out = tmp_path / "parameters.md"
    proc = run("params", "--markdown", out)
    assert proc.returncode == 0 and proc.stdout == "", proc.stderr
    assert out.read_text() == PARAMETERS_MD.read_text(), \
        "docs/parameters.md is stale: run `eha-fdd params --markdown docs/parameters.md`"


def test_parameter_reference_has_one_row_per_declared_parameter():
    rows = {m.group(1): m.group(0) for m in re.finditer(r"^\| `([a-z0-9_.]+)` \|.*$", PARAMETERS_MD.read_text(), re.M)}
    sections = [("", DetectorParams()), ("bench.", BenchParams()), ("scenario.", ScenarioParams()),
                ("live.", LiveBenchParams())]
    names = [(name, f) for prefix, obj in sections for name, f, _ in iter_fields(obj, prefix)]
    assert set(rows) == {name for name, _ in names}
    for name, f in names:
        assert f.metadata["unit"] in rows[name] and f.metadata["source"].replace("|", "\\|") in rows[name]
    assert "| `detection.error_window` | integer | `200` | [1, 1e+06] | samples |" in rows["detection.error_window"]
    assert "(0, inf)" in rows["detection.variance_threshold_n2_per_s2"]


# ------------------------------------------------------------------ replay --report / --annotate
def _cropped(src: Path, dst: Path, start_s: float, end_s: float, holes=()) -> Path:
    """A short contract recording cut from a reference one, with samples removed at ``holes``
    (stamp ranges [a, b) in s), written by the project's own writer.
    """
    import numpy as np

    from eha_fdd.io.recordings import read_recording, write_recording

    s = read_recording(src)
    keep = (s.stamp_s >= start_s) & (s.stamp_s < end_s)
    for a, b in holes:
        keep &= ~((s.stamp_s >= a - 1e-9) & (s.stamp_s < b - 1e-9))
    sig = dict(t=s.stamp_s[keep], position_m=s.position_m[keep], speed_rad_per_s=s.speed_rad_per_s[keep],
               torque_n_m=s.torque_n_m[keep], reference_m=s.reference_m[keep], load_force_n=s.load_force_n[keep])
    return write_recording(dst, {k: np.asarray(v) for k, v in sig.items()}, with_optional=False)


HOLES = [(19.2, 19.3), (19.9, 19.901), (19.95, 19.952)]   # one observer restart, 3 missing samples


@pytest.fixture(scope="module")
def short_bags(tmp_path_factory):
    work = tmp_path_factory.mktemp("view")
    return {"jammed": _cropped(BAGS / "case9", work / "jammed", 18.5, 21.5, HOLES),
            "free": _cropped(BAGS / "case9-counterpart", work / "free", 18.5, 21.5), "work": work}


@pytest.fixture(scope="module")
def replays(short_bags):
    """Run replay --json of both short recordings with --report, and of the jammed one with --annotate."""
    work = short_bags["work"]
    from test_cli import run_parallel
    return run_parallel({
        "jammed": ("replay", short_bags["jammed"], "--json", "--report", work / "report",
                   "--annotate", work / "annotated"),
        "free": ("replay", short_bags["free"], "--json", "--report", work / "report"),
        "plain": ("replay", short_bags["jammed"], "--json"),
    })


def test_report_and_annotate_keep_the_json_contract(replays):
    jammed, plain = verdict(replays["jammed"]), verdict(replays["plain"])
    assert jammed == plain and jammed["jam"] and abs(jammed["jam_stamp"] - 20.123) < 0.02
    assert jammed["samples"] == 3000 - 100 - 3
    assert verdict(replays["free"])["jam"] is False
    assert replays["jammed"].stderr.count("\n") == 2 and "wrote" in replays["jammed"].stderr


def _pixels(png: Path, rgb) -> int:
    import numpy as np
    from matplotlib.image import imread

    img = (imread(png)[..., :3] * 255).round().astype(int)
    return int(np.all(img == rgb, axis=-1).sum())


TAB_RED, TAB_BLUE = (214, 39, 40), (31, 119, 180)


def test_report_image_and_page(short_bags, replays):
    import base64
    import json

    from matplotlib.image import imread

    report = short_bags["work"] / "report"
    for name, colour, other in (("jammed", TAB_RED, TAB_BLUE), ("free", TAB_BLUE, TAB_RED)):
        png, page = report / f"{name}.png", (report / f"{name}.html").read_text()
        assert imread(png).shape[:2] == (1440, 800)              # 10 x 18 in at 80 dpi
        assert _pixels(png, colour) > 1000 and _pixels(png, other) < 50   # the run drawn in its verdict's colour
        embedded = re.search(r'src="data:image/png;base64,([^"]+)"', page).group(1)
        assert base64.b64decode(embedded) == png.read_bytes()    # self-contained
        shown = json.loads(re.search(r'<pre id="verdict">(.*?)</pre>', page).group(1).replace("&quot;", '"'))
        assert shown == json.loads(replays[name].stdout)
        assert "<code>detection.variance_threshold_n2_per_s2</code>" in page and "/eha/load_force" in page
    assert "JAM at stamp 20.1" in (report / "jammed.html").read_text()


def test_report_statistics_find_the_holes(short_bags):
    from eha_fdd.core.params import DetectorParams
    from eha_fdd.io.recordings import read_recording
    from eha_fdd.app.report import input_statistics

    stats = input_statistics(short_bags["jammed"], read_recording(short_bags["jammed"]), DetectorParams())
    assert (stats["holes"], stats["missing_samples"], stats["observer_restarts"]) == (3, 103, 1)
    assert stats["topics"]["/eha/position"] == {"type": "sensor_msgs/msg/JointState", "messages": 2897}
    assert stats["ranges"]["load_force_n"][1] > 13e3


def test_annotated_bag_holds_the_recording_and_the_replay(short_bags, replays):
    import numpy as np
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from eha_fdd.core.pipeline import Detector
    from eha_fdd.io.recordings import read_recording

    store = get_typestore(Stores.ROS2_JAZZY)

    def messages(path):
        by_topic = {}
        with Reader(path) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
            for c, log_ns, raw in reader.messages():
                by_topic.setdefault(c.topic, []).append((log_ns, bytes(raw)))
        return types, by_topic

    (orig_types, orig), (types, ann) = messages(short_bags["jammed"]), messages(short_bags["work"] / "annotated")
    for topic, msgs in orig.items():                        # every original message, byte for byte
        assert types[topic] == orig_types[topic] and ann[topic] == msgs
    vector = "geometry_msgs/msg/Vector3Stamped"
    assert {t: types[t] for t in set(types) - set(orig_types)} == {
        "/eha_fdd/disturbance": "geometry_msgs/msg/WrenchStamped", "/eha_fdd/indicators": vector,
        "/eha_fdd/jam": "std_msgs/msg/Bool"}
    s = read_recording(short_bags["jammed"])
    out = Detector(DetectorParams()).run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m,
                                         s.stamp_ns)
    dist = [store.deserialize_cdr(raw, "geometry_msgs/msg/WrenchStamped") for _, raw in ann["/eha_fdd/disturbance"]]
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in dist]
    assert stamps == s.stamp_ns.tolist() == [t for t, _ in ann["/eha_fdd/disturbance"]]   # log time = stamp here
    # one message per sample carries the evaluator's inputs too, in the default method's layout, as the live
    # detector's does
    from eha_fdd.core.pipeline import METHOD_INPUTS
    layout = contract.disturbance_layout(METHOD_INPUTS[DetectorParams().detection.method])
    assert {m.header.frame_id for m in dist} == {layout}
    for field, name, _, _ in contract.DISTURBANCE_LAYOUTS[layout]:
        part, axis = field.split(".")[1:]
        assert np.array_equal([getattr(getattr(m.wrench, part), axis) for m in dist], out[name], equal_nan=True), name
    ind = [store.deserialize_cdr(raw, vector) for _, raw in ann["/eha_fdd/indicators"]]
    every = DetectorParams().service.indicator_decimation               # decimated as the live evaluator's
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in ind] == s.stamp_ns[::every].tolist()
    assert np.array_equal([m.vector.x for m in ind], out["variance_n2_per_s2"][::every], equal_nan=True)
    jam = [(t, store.deserialize_cdr(raw, "std_msgs/msg/Bool").data) for t, raw in ann["/eha_fdd/jam"]]
    first_true = next(t for t, v in jam if v)
    assert first_true / 1e9 == json.loads(replays["jammed"].stdout)["jam_stamp"]
    assert jam[0] == (s.stamp_ns[0], False) and all(v for t, v in jam if t >= first_true)
    assert 3 <= len(jam) <= 5                                # first sample, change, then every second
    assert (short_bags["work"] / "annotated" / "ground_truth.json").is_file() is False  # none in the source


def test_annotate_never_overwrites(short_bags, replays):
    from test_cli import assert_one_line_error
    target = short_bags["work"] / "annotated"
    before = sorted(p.stat().st_mtime_ns for p in target.iterdir())
    assert_one_line_error(run("replay", short_bags["free"], "--annotate", target), str(target), "already exists")
    assert sorted(p.stat().st_mtime_ns for p in target.iterdir()) == before


def test_annotating_a_recording_with_live_outputs_puts_the_replay_beside_them(short_bags, replays):
    from rosbags.rosbag2 import Reader

    source, target = short_bags["work"] / "annotated", short_bags["work"] / "annotated-twice"
    proc = run("replay", source, "--annotate", target, "--json")
    assert verdict(proc) == json.loads(replays["jammed"].stdout) and "/replay/eha_fdd/*" in proc.stderr
    with Reader(target) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/replay/eha_fdd/disturbance"] == counts["/eha_fdd/disturbance"] == 2897
    assert counts["/replay/eha_fdd/jam"] == counts["/eha_fdd/jam"]


def test_foxglove_layout_is_generated_and_plots_the_annotated_topics(short_bags, replays):
    import json
    from rosbags.rosbag2 import Reader

    from eha_fdd.io.annotate import LAYOUT_FILE, layout_text

    assert LAYOUT_FILE.read_text() == layout_text(), "run `python -m eha_fdd.io.annotate` to regenerate it"
    layout = json.loads(LAYOUT_FILE.read_text())
    with Reader(short_bags["work"] / "annotated") as reader:
        topics = {c.topic for c in reader.connections}
    paths = [p["value"] for panel in layout["configById"].values() for p in panel["paths"]]
    assert {p.split(".")[0] for p in paths} <= topics and "/eha_fdd/jam.data" in paths
    assert "/eha_fdd/disturbance.wrench.force.x" in paths
    # the default method's layout (eha/stall_scaled) sends the scaled push where |e| is in stall's
    labels = {p["label"]: p["value"] for panel in layout["configById"].values() for p in panel["paths"]}
    assert labels["scaled push"] == "/eha_fdd/disturbance.wrench.force.z" and "abs(e)" not in labels

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


# ------------------------------------------------------------------ progress bars
def _on_a_terminal(*args) -> tuple[str, str]:
    """Run eha-fdd with stderr on a pseudo-terminal (as in an interactive shell); (stdout, terminal text)."""
    import fcntl
    import os
    import pty
    import struct
    import termios

    from test_cli import EHA_FDD, _env

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))   # 100 columns
    proc = subprocess.Popen([*EHA_FDD, *map(str, args)], stdout=subprocess.PIPE, stderr=slave, env=_env(), text=True)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:          # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    out, _ = proc.communicate(timeout=120)
    os.close(master)
    assert proc.returncode == 0
    return out, b"".join(chunks).decode(errors="replace")


def test_progress_bar_on_a_terminal_only_and_never_with_json(short_bags, replays):
    out, terminal = _on_a_terminal("replay", short_bags["free"])
    assert "read free" in terminal and "msg" in terminal and "%|" in terminal    # tqdm's bar
    assert "%|" not in out
    out, terminal = _on_a_terminal("replay", short_bags["free"], "--json")
    assert "%|" not in terminal and json.loads(out)["jam"] is False
    for proc in replays.values():     # stderr a pipe: no bar, no carriage returns
        assert "%|" not in proc.stderr and "\r" not in proc.stderr


# ------------------------------------------------------------------ Foxglove live view
def test_run_foxglove_serves_the_signals_over_websocket():
    import asyncio
    import socket
    import struct
    import time

    import websockets
    from rosbags.typesys import Stores, get_typestore

    from conftest import dds_domain
    from test_cli import EHA_FDD, _env

    with socket.socket() as s:   # a free port on loopback
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**_env(), "ROS_DOMAIN_ID": str(dds_domain(66))}
    # the run lasts until the client has its messages (SIGINT then), however slow the machine
    proc = subprocess.Popen([*EHA_FDD, "run", "--foxglove", str(port), "--duration", "120"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    from eha_fdd import contract
    expected = {topic.path for topic in contract.ALL}   # every topic of the contract, as a recording names it
    store = get_typestore(Stores.ROS2_JAZZY)

    async def client():
        deadline = time.monotonic() + 60
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline, "no Foxglove server came up"
                await asyncio.sleep(0.2)
        channels, got = {}, {}
        async with ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            while set(channels.values()) != expected:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg["op"] == "advertise":
                    channels.update({c["id"]: c["topic"] for c in msg["channels"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": cid, "channelId": cid} for cid in channels]}))
            while not {"/eha/position", "/eha_fdd/indicators", "/eha_fdd/jam"} <= set(got):
                data = await asyncio.wait_for(ws.recv(), 45)
                if isinstance(data, bytes) and data[0] == 1:   # message data: op, subscription, log time, payload
                    got.setdefault(channels[struct.unpack_from("<I", data, 1)[0]], data[13:])
        return channels, got

    try:
        channels, got = asyncio.run(client())
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    assert f"ws://127.0.0.1:{port}" in out and "interrupted (SIGINT)" in out
    position = store.deserialize_cdr(got["/eha/position"], "sensor_msgs/msg/JointState")
    assert position.header.stamp.sec >= 17 and 0.0 < position.position[0] < 0.2   # the bench's stamps, in m
    indicators = store.deserialize_cdr(got["/eha_fdd/indicators"], "geometry_msgs/msg/Vector3Stamped")
    assert indicators.header.stamp.sec >= 17
    assert isinstance(store.deserialize_cdr(got["/eha_fdd/jam"], "std_msgs/msg/Bool").data, bool)
