"""Worst-case false-alarm search: the jam margin agrees with the latch, and the command is
reproducible from its seed.
"""
from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.studies.table import detect
from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import LATCH_ALONE, LATCH_EITHER, LATCH_INPUTS, jam_margin, latch_ratio

EHA_FDD = Path(sys.executable).parent / "eha-fdd"


@pytest.fixture(scope="module")
def runs():
    """Case 5 jammed and free at the same 14 kN, shortened to 3 s of motion."""
    return [simulate(with_(table_case(5, counterpart=c), end_s=23.0)) for c in (False, True)]


def _params(method: str, **thresholds) -> DetectorParams:
    d = DetectorParams()
    return replace(d, detection=replace(d.detection, method=method, **thresholds))


@pytest.mark.parametrize("method", sorted(LATCH_INPUTS))
def test_margin_is_at_least_one_exactly_when_the_latch_rises(runs, method):
    outcomes = set()
    for sig in runs:
        p = _params(method)
        out = detect(sig, p)
        margin = jam_margin(out, p.detection)
        assert (margin >= 1.0) == bool(out["jam"].any())
        outcomes.add(margin >= 1.0)
        # thresholds at the indicators of the closest sample: margin exactly 1, and the flag rises;
        # one ulp higher on the deciding threshold, margin and latch agree again
        tests = LATCH_INPUTS[method]
        ratio = latch_ratio(out, p.detection)
        k = int(np.nanargmax(np.where(out["armed"], ratio, np.nan)))
        if method in LATCH_EITHER or method in LATCH_ALONE:
            # a test may decide alone: every threshold scaled to that sample's margin, the deciding
            # one exactly at its indicator there (of an AND, its smallest ratio)
            if ratio[k] <= 0:
                continue
            edge = {tau: getattr(p.detection, tau) * float(ratio[k]) for _, tau in tests}
            own = [out[name][k] / getattr(p.detection, tau) for name, tau in tests]
            cut = 0 if method in LATCH_EITHER else len(tests) - LATCH_ALONE[method]
            alone = max(range(cut, len(tests)), key=own.__getitem__)
            lead = alone if not cut or own[alone] >= min(own[:cut]) else min(range(cut), key=own.__getitem__)
            (lead_name, lead_tau) = tests[lead]
            edge[lead_tau] = float(out[lead_name][k])
        else:
            if any(out[name][k] <= 0 for name, _ in tests):
                continue
            edge, lead_tau = {tau: float(out[name][k]) for name, tau in tests}, tests[0][1]
        for taus, expect_one in ((edge, True), ({**edge, lead_tau: np.nextafter(edge[lead_tau], np.inf)}, None)):
            q = _params(method, **taus)
            out_q = detect(sig, q)
            margin_q = jam_margin(out_q, q.detection)
            if expect_one:
                assert margin_q == 1.0 and out_q["jam"].any()
            assert (margin_q >= 1.0) == bool(out_q["jam"].any())
    assert outcomes == {True, False}, "the runs should give one flag and one quiet run"


def test_worst_case_command_is_reproducible_and_writes_its_report(tmp_path):
    def run(i):
        return subprocess.run([str(EHA_FDD), "worst-case", "--method", "thesis", "--method", "stall", "--budget", "4",
                               "--seed", "3", "--workers", "1", "--out", str(tmp_path / f"w{i}")],
                              capture_output=True, text=True, timeout=120)

    with ThreadPoolExecutor(max_workers=2) as pool:      # two commands of one process each
        procs = list(pool.map(run, range(2)))
    for proc in procs:
        assert proc.returncode == 0, proc.stderr
        assert "| thesis |" in proc.stdout and "| stall |" in proc.stdout
    reports = [json.loads((tmp_path / f"w{i}" / "worst_case.json").read_text()) for i in range(2)]
    assert reports[0] == reports[1]
    runs_ = reports[0]["runs"]
    assert len(runs_) <= 4 and {r["stage"] for r in runs_} == {"random", "refine"}
    assert {r.get("refined_for") for r in runs_ if r["stage"] == "refine"} == {"thesis", "stall"}
    for m in ("thesis", "stall"):
        assert reports[0]["worst"][m]["margins"][m] == max(r["margins"][m] for r in runs_)
    md = (tmp_path / "w0" / "worst_case.md").read_text()
    assert "## thesis" in md and "## stall" in md and "Top 5" in md
    assert (tmp_path / "w0" / "worst_case.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
