"""The contract module is the one copy of the topics: the README's table, the nodes, recordings,
record/play, annotate and the live view all take their topics from it.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from eha_fdd import contract

README = Path(__file__).resolve().parents[1] / "README.md"
NOTES = Path(__file__).resolve().parents[2] / "shared" / "notes" / "interface-contract.md"


def test_readme_topic_table_is_the_contract_modules():
    assert contract.topic_table() in README.read_text(), "regenerate the README table from contract.topic_table()"


def test_input_order_is_the_estimators():
    import inspect

    from eha_fdd.core.pipeline import Estimator

    args = list(inspect.signature(Estimator.step).parameters)[1:5]
    assert [a.split("_")[0] for a in args] == list(contract.INPUT_PARTS)
    assert [t.name.split("/")[1].split("_")[0] for t in contract.INPUTS] == ["torque", "position", "motor", "position"]


def test_every_consumer_reads_the_contract():
    from eha_fdd.io import annotate, recordings
    from eha_fdd.ros import record_play

    assert list(recordings.REQUIRED) == [t.path for t in contract.INPUTS]
    assert set(annotate.OUTPUTS) == {t.path for t in contract.REPLAY_OUTPUTS}
    assert set(record_play.TOPICS) == {t.path for t in contract.ALL}


def test_shared_contract_names_and_types_are_kept():
    """The contract notes' tables (when present beside the repository) name the same topics and types."""
    if not NOTES.is_file():
        pytest.skip(f"{NOTES} not beside the repository")
    text = NOTES.read_text()
    for t in (*contract.INPUTS, contract.LOAD_FORCE, *contract.PRESSURES, *contract.LOAD_SIM, contract.JAM,
              contract.DISTURBANCE, contract.DIAGNOSTICS):
        assert f"`{t.path}`" in text, t
        assert f"`{t.msgtype}" in text, t


def test_no_module_outside_the_contract_spells_a_topic():
    root = Path(__file__).resolve().parents[1] / "eha_fdd"
    names = {t.name for t in contract.ALL} - {"/diagnostics"}
    for path in root.rglob("*.py"):
        if path.name == "contract.py":
            continue
        code = path.read_text()
        for name in names:
            assert f'"{name}"' not in code and f'"/{name}"' not in code, (path, name)


def test_readme_rosbag2_regex_records_the_contract_topics():
    """The README's ``ros2 bag record -e`` selects exactly the contract's topics (as ``eha-fdd record``), not
    the graph's others: the lifecycle nodes' transition events, /rosout, /parameter_events.
    """
    import re

    line = next(t for t in README.read_text().splitlines() if t.lstrip().startswith("ros2 bag record -s mcap"))
    regex = re.compile(line.split("-e '")[1].split("'")[0])
    assert all(regex.search(t.path) for t in contract.ALL)
    others = ["/rosout", "/parameter_events", "/tf"] + [f"/{n}/transition_event" for n in contract.NODES]
    assert not [t for t in others if regex.search(t)]
