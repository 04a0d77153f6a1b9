"""Fleet screening (eha-fdd screen) and the shared engine: every recording under the roots found once,
each line identical to that recording's `eha-fdd replay --json` (a fresh process of this checkout),
broken recordings reported with replay's one-line error while screening goes on, resumption, the
local and dask engines giving the same lines, and the fleet summary.
"""
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.params import DetectorParams
from eha_fdd.core.spec import ParameterError
from eha_fdd.engine import Engine
from eha_fdd.io.recordings import write_recording
from eha_fdd.io.screen import find_recordings, read_lines, screen, summarise, write_summary

REPO = Path(__file__).resolve().parents[1]
# this checkout's code, whatever console script the interpreter's environment holds
CLI = [sys.executable, "-m", "eha_fdd.app.cli"]
CONTRACT_KEYS = ("jam", "jam_stamp", "samples", "dropped", "duration_s")


def cli(*args, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, env=env, cwd=REPO,
                          timeout=timeout)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A fleet tree: the reference bags (through a symlink), two short synthetic recordings (MCAP
    jammed, SQLite3 free), a broken one, a symlink loop and a second link to one recording.
    """
    root = tmp_path_factory.mktemp("fleet")
    (root / "rig-a").mkdir()
    (root / "rig-a" / "reference").symlink_to(REPO / "bags", target_is_directory=True)
    (root / "rig-b" / "day1").mkdir(parents=True)
    write_recording(root / "rig-b" / "day1" / "jammed", simulate(with_(table_case(9), start_s=17.0, end_s=21.0)),
                    with_optional=False)
    free = with_(table_case(9, counterpart=True), start_s=17.0, end_s=21.0)
    write_recording(root / "rig-b" / "day1" / "free", simulate(free), storage="sqlite3")
    broken = root / "rig-b" / "broken"
    shutil.copytree(root / "rig-b" / "day1" / "jammed", broken)
    (mcap,) = broken.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:4000])
    (root / "rig-b" / "loop").symlink_to(root / "rig-b", target_is_directory=True)
    (root / "again").symlink_to(root / "rig-b" / "day1" / "free", target_is_directory=True)
    return root


def test_every_recording_once_symlinks_followed(fleet):
    found = [str(p.relative_to(fleet)) for p in find_recordings([fleet])]
    bags = sorted(p.name for p in (REPO / "bags").iterdir() if (p / "metadata.yaml").is_file())
    # os.walk order, sorted per directory: "again" (a link to day1/free) comes first and keeps it
    assert found == ["again"] + [f"rig-a/reference/{b}" for b in bags] + ["rig-b/broken", "rig-b/day1/jammed"]


def test_lines_are_replays_verdicts_and_errors(fleet, tmp_path):
    out = tmp_path / "fleet.jsonl"
    run = cli("screen", fleet, "--out", out, "--workers", "2")
    assert run.returncode == 0, run.stderr
    lines = read_lines(out)
    assert sorted(x["bag"] for x in lines) == sorted(map(str, find_recordings([fleet])))
    for line in lines:
        replay = cli("replay", line["bag"], "--json")
        if "error" in line:
            assert replay.returncode == 2 and set(line) == {"bag", "error"}
            assert replay.stderr.strip() == f"eha-fdd: {line['error']}" and "\n" not in line["error"]
        else:
            assert replay.returncode == 0, replay.stderr
            assert {k: line[k] for k in CONTRACT_KEYS} == json.loads(replay.stdout), line["bag"]
            assert set(line) == {"bag", "margin", *CONTRACT_KEYS}
            assert (line["margin"] >= 1.0) == line["jam"]
    assert [x["jam"] for x in sorted(lines, key=lambda x: x["bag"]) if "error" not in x].count(True) >= 2
    assert sum("error" in x for x in lines) == 1


def test_resumes_without_rewriting(fleet, tmp_path):
    out = tmp_path / "fleet.jsonl"
    bags = find_recordings([fleet])
    screen([fleet], out, DetectorParams(), Engine("local", 1))
    first = out.read_text()
    assert len(first.splitlines()) == len(bags)
    again = screen([fleet], out, DetectorParams(), Engine("local", 1))
    assert (again.found, again.skipped) == (len(bags), len(bags)) and out.read_text() == first
    # a run killed while writing its last line: that recording is screened again, the cut line kept
    kept, cut = first.splitlines()[:-1], first.splitlines()[-1]
    out.write_text("\n".join(kept) + "\n" + cut[: len(cut) // 2])
    third = screen([fleet], out, DetectorParams(), Engine("local", 1))
    assert third.skipped == len(bags) - 1
    text = out.read_text().splitlines()
    assert text[:-1] == kept + [cut[: len(cut) // 2]] and json.loads(text[-1]) == json.loads(cut)


def test_dask_local_cluster_gives_the_same_lines(fleet, tmp_path):
    pytest.importorskip("distributed")
    by = {}
    for kind in ("local", "dask"):
        out = tmp_path / f"{kind}.jsonl"
        screen([fleet], out, DetectorParams(), Engine(kind, 2))
        by[kind] = sorted(read_lines(out), key=lambda x: x["bag"])
    assert by["dask"] == by["local"] and len(by["local"]) == len(find_recordings([fleet]))


def test_engine_orders_and_indexes_results():
    jobs = [-3, 1, -4, 1, -5, 9]
    for kind, workers in (("local", 1), ("local", 2), ("dask", 2)):
        if kind == "dask":
            pytest.importorskip("distributed")
        with Engine(kind, workers) as engine:
            assert list(engine.map(abs, jobs)) == [abs(j) for j in jobs]
            assert sorted(engine.as_completed(abs, jobs)) == [(i, abs(j)) for i, j in enumerate(jobs)]


def _malloc_probe(_) -> tuple[str | None, str | None, int]:
    """This worker's MALLOC_TRIM_THRESHOLD_ and OMP_NUM_THREADS, and the minor page faults of 200
    1-MiB arrays made, written and freed: with glibc's dynamic mmap threshold the memory of the first
    is reused (a few hundred faults in all); with the threshold fixed at 128 KiB, as setting
    MALLOC_TRIM_THRESHOLD_ does, each one is mmap'ed afresh (256 faults each, 51200 in all).
    """
    import resource

    import numpy as np

    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(200):
        np.ones(1 << 17)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    return os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("OMP_NUM_THREADS"), faults


def test_dask_workers_keep_glibc_malloc_defaults(monkeypatch):
    """The LocalCluster's workers run without dask's MALLOC_TRIM_THRESHOLD_ (which made each
    recording's arrays page-fault afresh: issue 16) and keep its other variables (OMP_NUM_THREADS=1).
    """
    pytest.importorskip("distributed")
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)   # a shell's own setting would be inherited
    with Engine("dask", 2) as engine:
        probes = list(engine.map(_malloc_probe, range(4)))
    for trim, omp, faults in probes:
        assert (trim, omp) == (None, "1") and faults < 200 * 256 // 8, probes


@pytest.mark.parametrize("kw, word", [(dict(workers=0), "--workers"),
                                      (dict(scheduler="tcp://127.0.0.1:1"), "--scheduler"),
                                      (dict(kind="spark"), "--engine")])
def test_engine_refuses_bad_options(kw, word):
    with pytest.raises(ParameterError, match=word):
        Engine(**kw)


def test_summary_table_and_plot(fleet, tmp_path):
    out = tmp_path / "fleet.jsonl"
    screen([fleet], out, DetectorParams(), Engine("local", 1))
    lines = read_lines(out)
    md, table, png = write_summary(lines, tmp_path / "summary")
    rows = list(csv.DictReader(table.open()))
    totals = summarise(lines)
    assert rows == [{k: str(v) for k, v in totals.items()}]
    ok = [x for x in lines if "error" not in x]
    assert totals["jammed"] + totals["free"] + totals["errors"] == len(lines) == len(find_recordings([fleet]))
    assert totals["hours screened"] == round(sum(x["duration_s"] for x in ok) / 3600, 4)
    assert totals["dropped samples"] == sum(x["dropped"] for x in ok)
    text = md.read_text()
    assert all(x["bag"] in text for x in lines if x.get("jam") or "error" in x)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("args, word", [(["missing-dir"], "missing-dir"), ([REPO / "docs"], "no rosbag2 recording")])
def test_cli_one_line_errors(tmp_path, args, word):
    run = cli("screen", *args, "--out", tmp_path / "x.jsonl")
    assert run.returncode == 2 and word in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert not (tmp_path / "x.jsonl").exists()
