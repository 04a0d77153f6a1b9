"""The recordings in bags/ replay to their recorded verdicts, through the installed command."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from eha_fdd.io.recordings import read_ground_truth

BAGS = Path(__file__).resolve().parent.parent / "bags"
EXPECTED = json.loads((BAGS / "expected.json").read_text())
CLI = Path(sys.executable).with_name("eha-fdd")


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_replay_matches_expected_and_ground_truth(name):
    run = subprocess.run([str(CLI), "replay", str(BAGS / name), "--json"], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout) == EXPECTED[name]
    truth = read_ground_truth(BAGS / name)
    verdict = EXPECTED[name]
    assert verdict["jam"] == truth["jammed"]
    if truth["jammed"]:  # raised after the lock engaged and within a second of the motion demand
        assert truth["jam_stamp"] < verdict["jam_stamp"] < truth["motion_start_stamp"] + 1.0
