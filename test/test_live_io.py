"""``eha-fdd record`` and ``eha-fdd replay --publish`` over DDS on localhost, run as a user would.

Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its own test
(50 + an index; test_live.py uses 60), so tests running at the same time do not hear each other.
Each test is bounded by a deadline well under 60 s, whatever the machine's load.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")

from conftest import dds_domain  # noqa: E402

from eha_fdd import contract  # noqa: E402
from eha_fdd.bench.scenarios import table_case, with_  # noqa: E402
from eha_fdd.bench.simulate import simulate  # noqa: E402
from eha_fdd.io.recordings import read_recording, write_recording  # noqa: E402

_SCRIPT = Path(sys.executable).parent / "eha-fdd"
EHA_FDD = [str(_SCRIPT)] if _SCRIPT.is_file() else [sys.executable, "-m", "eha_fdd.app.cli"]
DOMAIN_BASE = dds_domain(50)
TEST_BUDGET_S = 55.0
A_SAMPLES = 2500          # 2.5 s at 1 kHz
A_TOPICS = 11             # the 4 required inputs, the load force and the 6 optional bench topics


def _env(domain: int) -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(DOMAIN_BASE + domain)
    env.pop("PYTHONPATH", None)
    return env


class Deadline:
    def __init__(self, seconds: float = TEST_BUDGET_S):
        self.end = time.monotonic() + seconds

    def left(self, cap: float | None = None) -> float:
        left = max(0.1, self.end - time.monotonic())
        return min(left, cap) if cap is not None else left


class Background:
    """A process started by the test; stderr collected line by line by a thread."""

    def __init__(self, args, domain: int, cwd: Path):
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=_env(domain), cwd=cwd)
        self.lines: list[str] = []
        self._seen = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stderr:
            with self._seen:
                self.lines.append(line.rstrip("\n"))
                self._seen.notify_all()

    def wait_for_line(self, pattern: str, timeout: float) -> str:
        end = time.monotonic() + timeout
        with self._seen:
            while True:
                hit = next((line for line in self.lines if re.search(pattern, line)), None)
                if hit is not None:
                    return hit
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None and not self._reader.is_alive():
                    raise AssertionError(f"no line matching {pattern!r}; stderr: {self.lines}")
                self._seen.wait(min(left, 0.1))

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def finish(self, timeout: float) -> tuple[int, str, list[str]]:
        stdout = self.proc.stdout.read() if self.proc.wait(timeout=timeout) is not None else ""
        self._reader.join(timeout=5)
        return self.proc.returncode, stdout, self.lines

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)


def run(args, domain: int, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([*EHA_FDD, *map(str, args)], capture_output=True, text=True, env=_env(domain),
                          cwd=cwd, timeout=timeout)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode != 0
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def verdict(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1, proc.stdout
    return json.loads(lines[0])


def ns(stamps_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(stamps_s) * 1e9).astype(np.int64)


@pytest.fixture(scope="module")
def bag_a(tmp_path_factory) -> Path:
    """2.5 s of Table 5.1 case 1 (jammed at stamp 19.7 s) as a contract recording, 11 topics."""
    path = tmp_path_factory.mktemp("live_io") / "A"
    write_recording(path, simulate(with_(table_case(1), start_s=19.0, end_s=21.5)))
    return path


@pytest.fixture(scope="module")
def samples_a(bag_a):
    return read_recording(bag_a)


def test_record_while_publishing_gives_the_same_samples_and_verdict(bag_a, samples_a, tmp_path):
    deadline, domain = Deadline(), 0
    out = tmp_path / "B"
    recorder = Background([*EHA_FDD, "record", out, "--duration", "40"], domain, tmp_path)
    try:
        recorder.wait_for_line(rf"^eha-fdd record: recording {len(contract.ALL)} topics", deadline.left(15))
        play = run(["replay", bag_a, "--publish", "--rate", "1"], domain, tmp_path, deadline.left(30))
        assert play.returncode == 0, play.stderr
        assert play.stdout == "" and "Traceback" not in play.stderr
        summary = play.stderr.strip().splitlines()[-1]
        assert f"published {A_SAMPLES * A_TOPICS}/{A_SAMPLES * A_TOPICS} messages on {A_TOPICS} topics" in summary
        recorder.signal(signal.SIGINT)
        rc, stdout, lines = recorder.finish(deadline.left(15))
    finally:
        recorder.kill()
    assert rc == 0, lines
    assert stdout == "" and not any("Traceback" in line for line in lines), lines
    assert lines[-1].startswith(f"eha-fdd record: wrote {out} (mcap, stopped by SIGINT"), lines
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"

    b = read_recording(out)
    got = len(b.stamp_s)
    print(f"received {got}/{A_SAMPLES} samples; recorder: {lines[-1]}; player: {summary}")
    assert got >= 0.95 * A_SAMPLES, lines[-1]
    # the samples it has carry the same values as in A, paired by stamp
    index_a = {s: k for k, s in enumerate(ns(samples_a.stamp_s))}
    rows = np.array([index_a[s] for s in ns(b.stamp_s)])
    for field in ("position_m", "speed_rad_per_s", "torque_n_m", "reference_m", "load_force_n"):
        np.testing.assert_array_equal(getattr(b, field), getattr(samples_a, field)[rows], err_msg=field)

    with ThreadPoolExecutor(2) as pool:
        va, vb = pool.map(lambda bag: verdict(run(["replay", bag, "--json"], domain, tmp_path,
                                                  deadline.left(25))), (bag_a, out))
    assert va["jam"] is True and vb["jam"] == va["jam"]
    assert vb["samples"] == got
    lost_before_jam = set(ns(samples_a.stamp_s[samples_a.stamp_s <= va["jam_stamp"]])) - set(ns(b.stamp_s))
    if not lost_before_jam:
        assert vb["jam_stamp"] == va["jam_stamp"]


@pytest.mark.parametrize("kind", ["directory", "empty directory", "file"])
def test_record_refuses_an_existing_path(kind, tmp_path):
    out = tmp_path / "B"
    if kind == "file":
        out.write_text("keep")
    else:
        out.mkdir()
        if kind == "directory":
            (out / "metadata.yaml").write_text("keep")
    before = sorted((p.name, p.stat().st_mtime_ns, p.read_bytes() if p.is_file() else b"")
                    for p in [out, *out.glob("*")])
    proc = run(["record", out, "--duration", "1"], 1, tmp_path, 30)
    line = one_line_error(proc)
    assert proc.returncode == 2
    assert f"recording '{out}': already exists, not overwritten" in line
    after = sorted((p.name, p.stat().st_mtime_ns, p.read_bytes() if p.is_file() else b"")
                   for p in [out, *out.glob("*")])
    assert after == before


def _bad_bags(bag_a: Path, tmp_path: Path) -> list[Path]:
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    for f in bag_a.iterdir():
        (corrupt / f.name).write_bytes(f.read_bytes()[:1000] if f.suffix == ".mcap" else f.read_bytes())
    (tmp_path / "no_metadata").mkdir()
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    wrong = tmp_path / "wrong_type"
    with Writer(wrong, version=9) as w:   # /eha/position as FluidPressure
        w.add_connection("/eha/position", "sensor_msgs/msg/FluidPressure",
                         typestore=get_typestore(Stores.ROS2_JAZZY))
    return [tmp_path / "missing", tmp_path / "no_metadata", corrupt, wrong]


def test_bad_bags_give_the_messages_of_read_recording(bag_a, tmp_path):
    from eha_fdd.ros import record_play as live_io
    from eha_fdd.io.recordings import RecordingError

    for bag in _bad_bags(bag_a, tmp_path):    # all refused before rclpy starts
        with pytest.raises(RecordingError) as offline:
            read_recording(bag)
        with pytest.raises(RecordingError) as live:
            live_io.play(bag)
        assert str(live.value) == str(offline.value)
        assert len(str(live.value).splitlines()) == 1


def test_bad_arguments_are_one_line_errors(bag_a, tmp_path):
    deadline, domain = Deadline(), 2
    corrupt = _bad_bags(bag_a, tmp_path)[2]
    cases = ((["replay", corrupt, "--publish"], f"recording '{corrupt}': cannot be read"),
             (["replay", bag_a, "--publish", "--rate", "-1"], "--rate"),
             (["replay", bag_a, "--rate", "2"], "--publish"),
             (["replay", bag_a, "--publish", "--json"], "--json"),
             (["record", tmp_path / "X", "--topics", "/eha/nope"], "/eha/nope"),
             (["record", tmp_path / "X", "--duration", "0"], "--duration"))
    with ThreadPoolExecutor(3) as pool:
        procs = list(pool.map(lambda c: run(c[0], domain, tmp_path, deadline.left(40)), cases))
    for (_, needle), proc in zip(cases, procs):
        assert proc.returncode == 2
        assert needle in one_line_error(proc)
    assert not (tmp_path / "X").exists()


def test_sigterm_closes_a_readable_bag(bag_a, samples_a, tmp_path):
    deadline, domain = Deadline(), 3
    out = tmp_path / "B"
    recorder = Background([*EHA_FDD, "record", out, "--storage", "sqlite3"], domain, tmp_path)
    player = None
    try:
        recorder.wait_for_line(r"^eha-fdd record: recording", deadline.left(15))
        player = Background([*EHA_FDD, "replay", bag_a, "--publish"], domain, tmp_path)
        recorder.wait_for_line(r"^eha-fdd record: receiving", deadline.left(20))
        time.sleep(1.5)   # into the 2.5 s recording: the recorder is stopped mid-stream
        recorder.signal(signal.SIGTERM)
        rc, stdout, lines = recorder.finish(deadline.left(15))
        assert player.finish(deadline.left(20))[0] == 0
    finally:
        for p in (recorder, player):
            if p is not None:
                p.kill()
    assert rc == 0 and not any("Traceback" in line for line in lines), lines
    assert "stopped by SIGTERM" in lines[-1], lines
    assert (out / "metadata.yaml").is_file()
    b = read_recording(out)
    assert 0 < len(b.stamp_s) < A_SAMPLES, lines[-1]
    index_a = {s: k for k, s in enumerate(ns(samples_a.stamp_s))}
    rows = np.array([index_a[s] for s in ns(b.stamp_s)])
    np.testing.assert_array_equal(b.position_m, samples_a.position_m[rows])


KILL_FLUSH_S = 1.0        # the recorder's default --flush-interval
KILL_SLACK_S = 0.5        # delivery to the recorder on a loaded machine, on top of the flush interval


def _publish_until_killed(recorder: Background, deadline: Deadline, domain: int, publish_s: float,
                          kill_after_s: float) -> tuple[int, list[tuple[int, int]]]:
    """Publish the four inputs at 1 kHz stamps (in 10 ms bursts) from this process, SIGKILL the
    recorder ``kill_after_s`` into it and go on until ``publish_s``. (kill time, ns since the
    epoch; [(wall ns when a burst was out, samples published by then)]).
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_BASE + domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node("kill_test_publisher", context=context)
    try:
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        pubs = [(node.create_publisher(JointState, t.path, qos), t.field) for t in contract.INPUTS]
        while not all(p.get_subscription_count() for p, _ in pubs):
            assert deadline.left() > 20, "the recorder never subscribed"
            time.sleep(0.05)
        time.sleep(0.5)   # discovery of the reverse direction
        sent, done, killed_ns = 0, [], None
        t0 = time.monotonic()
        while (elapsed := time.monotonic() - t0) < publish_s:
            if killed_ns is None and elapsed >= kill_after_s:
                killed_ns = time.time_ns()
                recorder.signal(signal.SIGKILL)
            for k in range(sent, int(elapsed * 1000) + 1):
                stamp = 100_000_000_000 + k * 1_000_000
                for pub, fld in pubs:
                    msg = JointState(name=["eha"], **{fld: [0.0]})
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                    pub.publish(msg)
                sent = k + 1
            done.append((time.time_ns(), sent))
            time.sleep(0.01)
        return killed_ns, done
    finally:
        node.destroy_node()
        context.shutdown()


@pytest.mark.parametrize("storage, domain", [("mcap", 4), ("sqlite3", 5)])
def test_sigkill_loses_at_most_the_flush_interval_and_reindex_recovers_the_rest(storage, domain, tmp_path):
    deadline = Deadline()
    out = tmp_path / "B"
    recorder = Background([*EHA_FDD, "record", out, "--storage", storage,
                           "--topics", *(t.path for t in contract.INPUTS)], domain, tmp_path)
    try:
        recorder.wait_for_line(r"^eha-fdd record: recording", deadline.left(15))
        killed_ns, done = _publish_until_killed(recorder, deadline, domain, publish_s=4.0, kill_after_s=3.5)
        assert recorder.proc.wait(timeout=deadline.left(10)) == -signal.SIGKILL
    finally:
        recorder.kill()
    assert not (out / "metadata.yaml").exists()
    refused = one_line_error(run(["replay", out, "--json"], domain, tmp_path, deadline.left(20)))
    assert f"`eha-fdd reindex {out}` can recover it" in refused

    rebuilt = run(["reindex", out], domain, tmp_path, deadline.left(30))
    assert rebuilt.returncode == 0 and rebuilt.stdout == "" and "Traceback" not in rebuilt.stderr, rebuilt.stderr
    assert len(rebuilt.stderr.strip().splitlines()) == 1, rebuilt.stderr
    assert re.match(rf"eha-fdd reindex: rebuilt {out} \({storage}, B\.(mcap|db3)\)", rebuilt.stderr)
    assert (out / "before-reindex").is_dir()
    got = verdict(run(["replay", out, "--json"], domain, tmp_path, deadline.left(25)))
    kept = read_recording(out)
    assert got["samples"] == len(kept.stamp_ns) > 0
    # what it holds is every sample from the first on, none missing, ...
    np.testing.assert_array_equal(kept.stamp_ns, 100_000_000_000 + np.arange(len(kept.stamp_ns)) * 1_000_000)
    # ... and at least what was published a flush interval (plus delivery) before the kill
    published = max(n for t, n in done if t <= killed_ns)
    due = max((n for t, n in done if t <= killed_ns - (KILL_FLUSH_S + KILL_SLACK_S) * 1e9), default=0)
    print(f"{storage}: kept {len(kept.stamp_ns)} of {published} samples published before the SIGKILL "
          f"(lost {(published - len(kept.stamp_ns)) / 1000:.3f} s; flush interval {KILL_FLUSH_S} s)")
    assert len(kept.stamp_ns) >= due > 0, rebuilt.stderr
