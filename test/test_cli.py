"""The installed ``eha-fdd`` console script, run as a user would (subprocess).

The expensive commands (simulate 3x, replay, calibrate, demo, plot) run two at a time in
module-scoped fixtures; the tests then check their outputs.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import yaml

from eha_fdd.io import param_file as config_file
from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import Detector
from eha_fdd.io.recordings import read_ground_truth, read_recording

REPO = Path(__file__).resolve().parent.parent
_SCRIPT = Path(sys.executable).parent / "eha-fdd"
# the console script of this interpreter's environment (the venv); elsewhere (a colcon install puts
# it in lib/eha_fdd, off PATH) the same entry point through the module
EHA_FDD = [str(_SCRIPT)] if _SCRIPT.is_file() else [sys.executable, "-m", "eha_fdd.app.cli"]
CONFIG = REPO / "config" / "eha_fdd.yaml"
VERDICT_KEYS = {"jam", "jam_stamp", "samples", "dropped", "duration_s"}


def _env():
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["MPLBACKEND"] = "Agg"
    env.pop("PYTHONPATH", None)
    return env


def run(*args, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([*EHA_FDD, *map(str, args)], capture_output=True, text=True, env=_env(),
                          cwd=cwd, timeout=timeout)


def run_parallel(jobs: dict, cwd=None, workers: int = 2) -> dict:
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {name: pool.submit(run, *args, cwd=cwd) for name, args in jobs.items()}
        return {name: f.result() for name, f in futures.items()}


def verdict(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1, proc.stdout                  # exactly one JSON object, nothing else
    obj = json.loads(lines[0])
    assert isinstance(obj, dict) and set(obj) == VERDICT_KEYS
    return obj


def assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    assert proc.returncode != 0
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def write_params(path: Path, body: dict) -> Path:
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": body}}))
    return path


def three_topic_bag(path: Path) -> Path:
    """A recording without /eha/torque_command."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, field in (("/eha/position", "position"), ("/eha/motor_speed", "velocity"),
                             ("/eha/position_reference", "position")):
            conn = w.add_connection(topic, "sensor_msgs/msg/JointState", typestore=store)
            for k in range(10):
                arrays = dict(position=np.zeros(0), velocity=np.zeros(0), effort=np.zeros(0))
                arrays[field] = np.array([0.05])
                msg = T["sensor_msgs/msg/JointState"](
                    header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=k * 10**6),
                                                    frame_id="eha"), name=["eha"], **arrays)
                w.write(conn, 10**9 + k * 10**6, store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    return path


def without_truth(src: Path, dst: Path) -> Path:
    """A copy of ``src`` without its ground_truth.json, as a recording from outside the project comes."""
    shutil.copytree(src, dst)
    (dst / "ground_truth.json").unlink()
    return dst


def corrupt_copy(src: Path, dst: Path) -> Path:
    """A copy of ``src`` with its storage file cut to a third."""
    shutil.copytree(src, dst)
    (f,) = dst.glob("*.mcap")
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 3])
    return dst


# ----------------------------------------------------------------------------- fixtures
BAD_PARAMS = {  # id -> (ros__parameters body, what the one-line message must name)
    "unknown-key": ({"detection": {"bogus_key": 1}}, "detection.bogus_key"),
    "negative-window": ({"detection": {"variance_window": -5}}, "detection.variance_window"),
    "unknown-bench-key": ({"bench": {"plant": {"nope": 1}}}, "bench.plant.nope"),
}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def phase1(work):
    """The simulations: case 1 (jammed) and case 2 (free) in MCAP, case 1 in SQLite3; demo; plot."""
    paths = {"c1": work / "case1", "c2": work / "case2", "c1sql": work / "case1-sqlite3"}
    procs = run_parallel({
        "demo": ("demo", "--offline"),
        "plot": ("plot", "--case", 1, "--out", work / "plots"),
        "c1": ("simulate", "--case", 1, "--out", paths["c1"]),
        "c2": ("simulate", "--case", 2, "--out", paths["c2"]),
        "c1sql": ("simulate", "--case", 1, "--out", paths["c1sql"], "--storage", "sqlite3"),
    }, cwd=work)
    return paths, procs


@pytest.fixture(scope="module")
def bags(phase1):
    paths, procs = phase1
    for name in paths:
        assert procs[name].returncode == 0, procs[name].stderr
        assert procs[name].stdout == ""                   # progress goes to stderr
    return paths, procs


@pytest.fixture(scope="module")
def demo_and_plot(phase1):
    return phase1[1]


@pytest.fixture(scope="module")
def replays(bags, work):
    """Everything that reads the recordings, and the error cases, two at a time."""
    paths, _ = bags
    existing = work / "existing.yaml"
    existing.write_text("keep me\n")
    broken = work / "broken.yaml"
    broken.write_text("/**: [\n")
    taken = work / "taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    not_a_bag = work / "not-a-bag"
    not_a_bag.mkdir()
    jobs = {
        "c1": ("replay", paths["c1"], "--json"),
        "c2": ("replay", paths["c2"], "--json"),
        "c1sql": ("replay", paths["c1sql"], "--json"),
        "c1params": ("replay", paths["c1"], "--json", "--params-file", CONFIG),
        "calibrate": ("calibrate", paths["c2"], "--out", work / "new.yaml"),
        "calibrate-baddir": ("calibrate", paths["c2"], "--out", work / "no-such-dir" / "new.yaml"),
        "human": ("replay", paths["c2"]),
        "calibrate-existing": ("calibrate", paths["c2"], "--out", existing),
        "calibrate-jammed": ("calibrate", paths["c2"], paths["c1"], "--out", work / "jammed.yaml"),
        "calibrate-flagged": ("calibrate", paths["c2"], without_truth(paths["c1"], work / "c1-untold"),
                              "--out", work / "flagged.yaml"),
        "broken-params": ("replay", paths["c1"], "--json", "--params-file", broken),
        "missing-bag": ("replay", work / "no-such-bag", "--json"),
        "not-a-bag": ("replay", not_a_bag, "--json"),
        "simulate-existing": ("simulate", "--case", 1, "--out", taken),
        "bad-args": ("simulate", "--case", 13, "--out", work / "x"),
        "missing-topic": ("replay", three_topic_bag(work / "three-topics"), "--json"),
        "corrupt": ("replay", corrupt_copy(paths["c2"], work / "corrupt"), "--json"),
    }
    for name, (body, _) in BAD_PARAMS.items():
        jobs[f"bad-{name}"] = ("replay", paths["c1"], "--json", "--params-file",
                               write_params(work / f"bad-{name}.yaml", body))
    return run_parallel(jobs, cwd=work)


# ----------------------------------------------------------------------------- simulate + replay
def test_simulate_writes_contract_recordings(bags):
    paths, procs = bags
    for name, path in paths.items():
        assert (path / "metadata.yaml").is_file()
        assert "13000 samples" in procs[name].stderr
    assert list(paths["c1"].glob("*.mcap")) and list(paths["c1sql"].glob("*.db3"))
    t1, t2 = read_ground_truth(paths["c1"]), read_ground_truth(paths["c2"])
    assert t1["jammed"] is True and t1["jam_stamp"] == pytest.approx(19.7)
    assert t2["jammed"] is False and t2["jam_stamp"] is None
    assert t1["motion_start_stamp"] == 20.0 and t1["scenario"]["name"] == "case1"


def test_replay_jammed_case(bags, replays):
    paths, _ = bags
    v = verdict(replays["c1"])
    truth = read_ground_truth(paths["c1"])
    assert v["jam"] is True
    assert 20.0 < v["jam_stamp"] < 21.0
    assert v["jam_stamp"] > truth["jam_stamp"]
    assert v["samples"] == 13000 and v["dropped"] == 0
    assert v["duration_s"] == pytest.approx(13.0, abs=1e-6)
    # jam_stamp is a sample stamp of the recording (1 ms grid from 17 s)
    assert round((v["jam_stamp"] - 17.0) * 1000) == pytest.approx((v["jam_stamp"] - 17.0) * 1000, abs=1e-6)


def test_replay_free_case(replays):
    v = verdict(replays["c2"])
    assert v["jam"] is False and v["jam_stamp"] is None
    assert v["samples"] == 13000 and v["dropped"] == 0
    assert v["duration_s"] == pytest.approx(13.0, abs=1e-6)
    assert '"jam_stamp": null' in replays["c2"].stdout


def test_replay_sqlite3_equals_mcap(replays):
    assert verdict(replays["c1sql"]) == verdict(replays["c1"])


def test_replay_same_verdict_with_committed_params_file(replays):
    assert verdict(replays["c1params"]) == verdict(replays["c1"])


def test_replay_human_readable(replays):
    proc = replays["human"]           # no --json: a one-line summary on stdout, exit 0
    assert proc.returncode == 0 and len(proc.stdout.splitlines()) == 1
    assert "never" in proc.stdout and "13000 samples" in proc.stdout


# ----------------------------------------------------------------------------- replay errors
@pytest.mark.parametrize("name", list(BAD_PARAMS))
def test_replay_bad_params_file(replays, name):
    assert_one_line_error(replays[f"bad-{name}"], BAD_PARAMS[name][1])


def test_replay_unreadable_params_file(replays, work):
    assert_one_line_error(replays["broken-params"], str(work / "broken.yaml"))


def test_replay_missing_bag_dir(replays, work):
    assert_one_line_error(replays["missing-bag"], str(work / "no-such-bag"))


def test_replay_not_a_bag(replays, work):
    assert_one_line_error(replays["not-a-bag"], str(work / "not-a-bag"), "metadata.yaml")


def test_replay_missing_topic(replays, work):
    assert_one_line_error(replays["missing-topic"], str(work / "three-topics"), "/eha/torque_command")


def test_replay_corrupt_storage(replays, work):
    assert_one_line_error(replays["corrupt"], str(work / "corrupt"))


# ----------------------------------------------------------------------------- simulate errors
def test_simulate_refuses_existing_directory(replays, work):
    d = work / "taken"
    line = assert_one_line_error(replays["simulate-existing"], str(d))
    assert "not overwritten" in line
    assert [p.name for p in d.iterdir()] == ["notes.txt"] and (d / "notes.txt").read_text() == "mine"


def test_bad_arguments_exit_nonzero(replays, work):
    proc = replays["bad-args"]
    assert proc.returncode != 0 and proc.stdout == "" and "Traceback" not in proc.stderr
    assert "--case" in proc.stderr
    assert not (work / "x").exists()


# ----------------------------------------------------------------------------- params
def test_params_output_equals_committed_config():
    proc = run("params")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == CONFIG.read_text(), \
        "config/eha_fdd.yaml is stale: run `eha-fdd params --write config/eha_fdd.yaml`"


def test_params_write_and_reload(tmp_path):
    out = tmp_path / "p.yaml"
    proc = run("params", "--write", out)
    assert proc.returncode == 0 and proc.stdout == ""
    assert out.read_text() == CONFIG.read_text()
    det, bench = config_file.load(out)
    assert det == DetectorParams()


def test_params_write_to_missing_directory(tmp_path):
    assert_one_line_error(run("params", "--write", tmp_path / "no-such-dir" / "p.yaml"), "no-such-dir")


# ----------------------------------------------------------------------------- calibrate
def test_calibrate_thresholds_are_factor_times_max_indicator(bags, replays, work):
    paths, _ = bags
    proc = replays["calibrate"]
    assert proc.returncode == 0, proc.stderr
    assert "model check: the disturbance estimate varies least" in proc.stdout    # the bench's own drive: no WARNING
    assert "WARNING: model check" not in proc.stdout
    assert "torque check: the torque balance with the chamber pressures gives" in proc.stdout
    assert "WARNING: torque check" not in proc.stdout
    assert "load check: the disturbance estimate rises by" in proc.stdout and "WARNING: load check" not in proc.stdout
    new = work / "new.yaml"
    det, bench = config_file.load(new)              # loadable by the same loader as the nodes
    # recompute the indicators of the free recording over the samples where the detector is armed
    d = DetectorParams().detection
    s = read_recording(paths["c2"])
    out = Detector(DetectorParams()).run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m)
    k = np.arange(len(s.stamp_s)) + 1               # samples seen
    armed = (k > round(d.warmup_s / d.sample_time_s)) & (k >= d.variance_window) & (k >= d.error_window)
    vmax = float(np.nanmax(out["variance_n2_per_s2"][armed]))
    emax = float(np.max(out["error_mean_m"][armed]))
    assert det.detection.variance_threshold_n2_per_s2 == pytest.approx(3.0 * vmax, rel=1e-12)
    assert det.detection.error_threshold_m == pytest.approx(1.25 * emax, rel=1e-12)
    # everything else is the default, and the file stays a generated parameter file
    rest = {f: v for f, v in vars(det.detection).items()
            if f not in ("variance_threshold_n2_per_s2", "error_threshold_m")}
    assert rest == {f: v for f, v in vars(d).items() if f in rest}
    assert det.eha == DetectorParams().eha and det.observer == DetectorParams().observer
    assert new.read_text().startswith("# eha_fdd parameters")
    assert "wrote" in proc.stdout and str(new) in proc.stdout
    # the free run's indicators are below the new thresholds: it stays free by construction
    assert 0 < vmax < det.detection.variance_threshold_n2_per_s2


def test_calibrate_sets_every_cusum_threshold_for_its_share_of_the_target(bags, work, capsys):
    """--target-hours: each of method cusum's k CUSUMs gets the threshold its own excursions' tail
    gives for one false alarm in k x the target hours (their OR: one in the target). Drifts of
    100 N (30 N for the 40 ms one, whose push stays under 52 N there; 0.03 scales of 600 N for the
    scaled one) give each CUSUM some 40 excursions on the free case 2 (none at the default drifts);
    the long span is 0.4 s here, as a 0.5 s one spans whole periods of case 2's 2 Hz sine and its
    push is hardly ever signed. In this process: the console script runs the installed package, not
    this checkout.
    """
    from eha_fdd.app.cli import main as cli
    from eha_fdd.io.replay import replay_whole
    from eha_fdd.studies.false_alarms import CUSUMS, TailFit, excursion_maxima

    paths, _ = bags
    drifts = {"detection": {"method": "cusum",   # the demand pushes calibrate sees: push_stiffness_n_per_m's
                            "cusum_drift_n": 100.0, "cusum_long_drift_n": 100.0, "cusum_short_drift_n": 30.0,
                            "cusum_scaled_drift": 0.03, "cusum_long_window_s": 0.4}}
    params = write_params(work / "low-drifts.yaml", drifts)
    out = work / "cusum.yaml"
    assert cli(["calibrate", str(paths["c2"]), "--out", str(out), "--params-file", str(params),
                "--target-hours", "10"]) == 0
    printed = capsys.readouterr().out
    given, _ = config_file.load(params)
    written, _ = config_file.load(out)
    _, o = replay_whole(paths["c2"], given)
    hours = float(o["armed"].sum()) * given.detection.sample_time_s / 3600.0
    assert len(CUSUMS) == 4
    for field, tau in CUSUMS:
        maxima = excursion_maxima(o[field])
        assert len(maxima) >= 20, field
        h = getattr(written.detection, tau)
        assert h == pytest.approx(TailFit.fit(maxima, hours).threshold(40.0), rel=1e-12), tau
        assert h != getattr(given.detection, tau) and f"-> {tau}" in printed
    assert "each for one false alarm in 40 h: together one in 10 h" in printed


def test_calibrate_refuses_existing_out(replays, work):
    line = assert_one_line_error(replays["calibrate-existing"], "existing.yaml")
    assert "not overwritten" in line
    assert (work / "existing.yaml").read_text() == "keep me\n"


def test_calibrate_out_in_missing_directory(replays):
    assert_one_line_error(replays["calibrate-baddir"], "no-such-dir")


def test_calibrate_refuses_a_recording_that_says_it_is_jammed(bags, replays, work):
    """Thresholds above a jam's own indicators would miss it: a recording whose ground truth says
    it is locked is refused, by name, and no file is written.
    """
    paths, _ = bags
    line = assert_one_line_error(replays["calibrate-jammed"], str(paths["c1"]))
    assert "ground_truth.json says the rod was locked from stamp 19.7 s" in line and "nominal" in line
    assert not (work / "jammed.yaml").exists()


def test_calibrate_names_a_recording_the_configured_detector_flags(replays, work):
    """Without ground truth a flag may be a false alarm of the uncalibrated thresholds: calibrated
    as asked, with a WARNING naming the recording and the flag's stamp.
    """
    proc = replays["calibrate-flagged"]
    assert proc.returncode == 0, proc.stderr
    (line,) = [x for x in proc.stdout.splitlines() if "c1-untold" in x]
    assert re.match(r"WARNING: recording '.*c1-untold': the detector as configured \(method stall_or_scaled\) "
                    r"flags a jam at stamp 20\.\d{3} s", line)
    assert (work / "flagged.yaml").is_file()
    assert sum(x.startswith("WARNING: recording") for x in proc.stdout.splitlines()) == 1   # not the free c2


# ----------------------------------------------------------------------------- demo, plot
def test_demo_detects_the_jam_and_not_the_free_run(demo_and_plot):
    proc = demo_and_plot["demo"]
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    jam_lines = [ln for ln in lines if ln.strip().startswith("jammed") and "offline: JAM at stamp" in ln]
    free_lines = [ln for ln in lines if ln.strip().startswith("free") and "offline: no jam" in ln]
    assert len(jam_lines) == 1 and len(free_lines) == 1, proc.stdout
    t = float(jam_lines[0].split("JAM at stamp ")[1].split()[0])
    assert 20.0 < t < 21.0
    assert "JAM" not in free_lines[0]


def test_plot_writes_a_png(demo_and_plot, work):
    import matplotlib.image

    proc = demo_and_plot["plot"]
    assert proc.returncode == 0, proc.stderr
    pngs = list((work / "plots").glob("*.png"))
    assert len(pngs) == 1 and pngs[0].name == "case1-2.png"
    data = pngs[0].read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000
    img = matplotlib.image.imread(pngs[0])
    height, width = img.shape[:2]
    assert height > width > 300
    # not a blank canvas
    assert np.std(img[..., :3]) > 0.05


def test_evaluate_tiny_harness_is_reproducible(tmp_path):
    """A few Monte-Carlo runs through the command, twice: same numbers, reports written."""
    import json
    outs = []
    for i in range(2):
        run = subprocess.run([str(_SCRIPT), "evaluate", "--runs", "2", "--seed", "7", "--method", "thesis",
                              "--method", "flow", "--out", str(tmp_path / f"e{i}"), "--json"],
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        outs.append(json.loads(run.stdout))
    assert outs[0] == outs[1]
    for m in ("thesis", "flow"):
        s = outs[0][m]
        assert s["free_runs"] == 2 and s["jammed_runs"] == 2
        for f in ("runs.json", "summary.md", "evaluation.png"):
            assert (tmp_path / "e0" / m / f).is_file()


def test_evaluate_refuses_calibration_seeds_among_the_evaluated_ones(tmp_path):
    proc = run("evaluate", "--runs", 10, "--seed", 100, "--calibrate-runs", 50, "--calibration-seed", 60,
               "--stress", "mass-3x", "--out", tmp_path / "out")
    assert_one_line_error(proc, "--calibration-seed 60", "60-109", "100-109")
    assert not (tmp_path / "out").exists()
    proc = run("evaluate", "--runs", 10, "--stress", "oil-0.5x", "--out", tmp_path / "out")
    assert proc.returncode == 2 and "oil-0.5x" in proc.stderr and "Traceback" not in proc.stderr


def test_operating_refuses_calibration_seeds_among_the_held_out_ones(tmp_path):
    # same seed, same random scenario: a threshold calibrated on held-out runs would be verified on itself
    proc = run("operating", "--calibration-runs", 1200, "--seed", 1000, "--free-runs", 10, "--jammed-runs", 10,
               "--cache", tmp_path / "cache", "--out", tmp_path / "out")
    assert_one_line_error(proc, "--calibration-seed 0", "0-1199", "1000-1009")
    assert not (tmp_path / "cache").exists()
