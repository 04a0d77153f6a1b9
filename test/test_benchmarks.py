"""The benchmark scripts still run (tiny sizes, nothing recorded): they cannot rot unnoticed.
Their figures are benchmarks, never asserted here.
"""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import dds_domain

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def _run(args, env=None, timeout=300):
    run = subprocess.run([sys.executable, *map(str, args), "--no-record"], capture_output=True, text=True,
                         timeout=timeout, env=env)
    assert run.returncode == 0, run.stderr
    return run.stdout


def test_core_speed_runs_with_tiny_sizes():
    out = _run([BENCHMARKS / "core_speed.py", 2000, "--batch", 20000])
    assert re.search(r"step\(\): p50 [\d.]+ us, p99 [\d.]+ us", out)
    assert "decisions identical" in out and re.search(r"run\(fast=True\): [\d,]+ samples/s", out)


def test_record_flush_runs_with_tiny_sizes():
    out = _run([BENCHMARKS / "record_flush.py", 1])
    for storage in ("mcap", "sqlite3"):
        assert re.search(rf"{storage}: 11000 messages \(1 s of 11 topics\): as before [\d,]+ msg/s, flushed every "
                         r"1 s [\d,]+ msg/s", out), out


def test_live_pipeline_runs_briefly():
    pytest.importorskip("rclpy")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(dds_domain(62)))
    out = _run([BENCHMARKS / "live_pipeline.py", "--duration", 3, "--no-compare"], env=env, timeout=180)
    m = re.search(r"main: +\w+ +depth +\d+, 3 s: (\d+) decisions, dropped \d+ \(nodes\)", out)
    assert m and int(m.group(1)) > 0, out
    assert re.search(r"CPU of a core: bench \d+%, detector \d+%, evaluator \d+%", out), out
