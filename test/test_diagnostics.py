"""hardware_id from service.hardware_id or the namespace, and config/diagnostic_aggregator.yaml."""
from pathlib import Path

import pytest
import yaml

from conftest import dds_domain, ros_client, spin_until

from eha_fdd.core.params import ServiceParams

AGGREGATOR = Path(__file__).resolve().parents[1] / "config" / "diagnostic_aggregator.yaml"
# each node's /diagnostics task (the nodes' publish_status calls)
TASKS = {"detector": "inputs", "evaluator": "jam", "bench": "timer"}


def test_hardware_id_is_the_parameter_else_the_namespace_else_eha():
    assert ServiceParams().hardware("/") == "eha"
    assert ServiceParams().hardware("/left") == "left"
    assert ServiceParams().hardware("/rig/left") == "rig/left"
    assert ServiceParams(hardware_id="rig-7").hardware("/left") == "rig-7"


def _analyzers() -> dict:
    return {k: v for k, v in yaml.safe_load(AGGREGATOR.read_text())["analyzers"]["ros__parameters"].items()
            if isinstance(v, dict)}


def _matches(analyzer: dict, name: str) -> bool:
    """Whether the analyzer takes ``name`` (GenericAnalyzer::match: exact or expected name, prefix, substring)."""
    return (name in analyzer.get("name", []) + analyzer.get("expected", [])
            or any(name.startswith(s) for s in analyzer.get("startswith", []))
            or any(s in name for s in analyzer.get("contains", [])))


def _owner(name: str) -> list[str]:
    return [key for key, a in _analyzers().items() if _matches(a, name)]


def test_aggregator_puts_each_actuators_tasks_in_its_own_analyzer():
    analyzers = _analyzers()
    assert all(a["type"] == "diagnostic_aggregator/GenericAnalyzer" for a in analyzers.values())
    for namespace in ("", "/left", "/right"):
        for node, task in TASKS.items():
            name = f"{namespace}/{node}: {task}"
            assert _owner(name) == [ServiceParams().hardware(namespace or "/")], name
    assert _owner("/other_node: status") == []


@pytest.fixture
def client(monkeypatch):
    pytest.importorskip("rclpy")
    yield from ros_client(monkeypatch, dds_domain(67), "diagnostics_client")


def test_bench_status_carries_the_namespace_or_the_parameter_as_hardware_id(client):
    from diagnostic_msgs.msg import DiagnosticArray

    from eha_fdd import contract
    from eha_fdd.ros.common import STATUS_QOS

    node, start = client
    seen = {}
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                             lambda msg: seen.update({s.name: s.hardware_id for s in msg.status}), STATUS_QOS)
    start("bench", {"live.wait_for_subscribers_s": 0.0, "scenario.duration_s": 1.0}, "/left")
    start("bench", {"live.wait_for_subscribers_s": 0.0, "scenario.duration_s": 1.0,
                    "service.hardware_id": "rig-7"}, "/right")
    assert spin_until(node, lambda: {"/left/bench: timer", "/right/bench: timer"} <= set(seen), 60.0), seen
    assert seen["/left/bench: timer"] == "left" and seen["/right/bench: timer"] == "rig-7"
    assert _owner("/left/bench: timer") == ["left"] and _owner("/right/bench: timer") == ["right"]
