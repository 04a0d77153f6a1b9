"""Seeing what the detector sees: parameter reference, replay report, annotated bag, progress bars,
Foxglove live view. The CLI is run as a user would (subprocess), on the reference recordings."""
from __future__ import annotations

import re
from pathlib import Path

from eha_fdd.bench.params import BenchParams, LiveBenchParams, ScenarioParams
from eha_fdd.core.params import DetectorParams, iter_fields

from test_cli import EHA_FDD, REPO, _env, run, verdict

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
