"""hardware_id from service.hardware_id or the namespace, and config/diagnostic_analyzers.yaml."""
import os
from pathlib import Path

import pytest
import yaml

from conftest import DisturbanceFeed, dds_domain, ros_client, spin_until

from eha_fdd.core.params import DetectorParams, ServiceParams

ANALYZERS = Path(__file__).resolve().parents[1] / "config" / "diagnostic_analyzers.yaml"
# each node's /diagnostics task (the nodes' publish_status calls)
TASKS = {"detector": "inputs", "evaluator": "jam", "bench": "timer"}
# (node, task) of every status the nodes send: the main ones and the incompatible-QoS one (QosEndpoints)
STATUSES = (*TASKS.items(), ("detector", "qos"), ("evaluator", "qos"))


def test_hardware_id_is_the_parameter_else_the_namespace_else_eha():
    assert ServiceParams().hardware("/") == "eha"
    assert ServiceParams().hardware("/left") == "left"
    assert ServiceParams().hardware("/rig/left") == "rig/left"
    assert ServiceParams(hardware_id="rig-7").hardware("/left") == "rig-7"


def _analyzers() -> dict:
    return {k: v for k, v in yaml.safe_load(ANALYZERS.read_text())["analyzers"]["ros__parameters"].items()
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
        for node, task in STATUSES:
            name = f"{namespace}/{node}: {task}"
            assert _owner(name) == [ServiceParams().hardware(namespace or "/")], name
    assert _owner("/other_node: status") == []


@pytest.fixture
def client(monkeypatch):
    pytest.importorskip("rclpy")
    yield from ros_client(monkeypatch, dds_domain(67), "diagnostics_client")


def test_every_nodes_status_carries_the_namespace_or_the_parameter_as_hardware_id(client):
    """Each task of the three nodes (and the detector's and evaluator's qos task): the namespace in /left,
    service.hardware_id in /right; the aggregator files them by status name, under the namespace.
    """
    from diagnostic_msgs.msg import DiagnosticArray

    from eha_fdd import contract
    from eha_fdd.ros.common import STATUS_QOS

    node, start = client
    seen = {}
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                             lambda msg: seen.update({s.name: s.hardware_id for s in msg.status}), STATUS_QOS)
    bench = {"live.wait_for_subscribers_s": 0.0, "scenario.duration_s": 1.0}
    for namespace, overrides in (("/left", {}), ("/right", {"service.hardware_id": "rig-7"})):
        for name in TASKS:
            start(name, {**(bench if name == "bench" else {}), **overrides}, namespace)
    names = {f"{ns}/{name}: {task}" for ns in ("/left", "/right") for name, task in STATUSES}
    assert spin_until(node, lambda: names <= set(seen), 90.0), sorted(names - set(seen))
    assert {seen[n] for n in names if n.startswith("/left/")} == {"left"}
    assert {seen[n] for n in names if n.startswith("/right/")} == {"rig-7"}
    for name in names:
        assert _owner(name) == [name.split("/")[1]], name


def test_jam_status_is_the_decision_stamped_beside_the_flag(client):
    """eha_fdd/jam_status (eha_fdd_interfaces/JamStatus): STALE with the method's thresholds before any
    residual; after a jam's residuals JAM, latched, the jam flag's stamp, the last sample's stamp, the two
    indicators the status reports and a margin over 1; the samples counted.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from eha_fdd_interfaces.msg import JamStatus
    from std_msgs.msg import Header

    from eha_fdd import contract
    from eha_fdd.ros.common import LATCHED_QOS, STATUS_QOS

    node, start = client
    start("evaluator", {"detection.warmup_s": 0.0, "detection.method": "thesis"})
    status, jam_stamp, diag = [], [], []
    node.create_subscription(JamStatus, contract.JAM_STATUS.name, status.append, LATCHED_QOS)
    node.create_subscription(Header, contract.JAM_STAMP.name, jam_stamp.append, LATCHED_QOS)
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                             lambda m: diag.extend(s for s in m.status if s.name == "/evaluator: jam"), STATUS_QOS)
    assert spin_until(node, lambda: status, 30.0)
    d = DetectorParams().detection
    first = status[0]
    assert (first.state, first.latched, first.samples, list(first.indicators)) == (JamStatus.STATE_STALE, False, 0, [])
    assert (first.hardware_id, first.method, first.header.frame_id) == ("eha", "thesis", contract.FRAME_ID)
    assert list(first.indicator_names) == ["variance_n2_per_s2", "error_mean_m"]
    assert list(first.thresholds) == [d.variance_threshold_n2_per_s2, d.error_threshold_m]

    feed = DisturbanceFeed(node)
    assert spin_until(node, lambda: feed.pub.get_subscription_count() > 0, 20.0)
    feed(400, 1e6, 1e-3)          # variance ~1e12 >> its threshold, error 1 mm >> 0.098 mm
    assert spin_until(node, lambda: jam_stamp and diag and status[-1].samples == 400
                      and {kv.key: kv.value for kv in diag[-1].values}["jam"] == "True", 30.0)
    last, values = status[-1], {kv.key: kv.value for kv in diag[-1].values}
    assert (last.state, last.latched, last.dropped) == (JamStatus.STATE_JAM, True, 0)
    assert last.jam_stamp == jam_stamp[0].stamp
    assert (last.header.stamp.sec, last.header.stamp.nanosec) == (0, 400_000_000)   # the 400th sample, 1 ms apart
    assert [f"{v:.4g}" for v in last.indicators] == [values["variance of disturbance rate [(N/s)^2]"],
                                                     values["moving average |e| [m]"]]
    assert last.margin >= 1.0
    # sent on the rise too, stamped with the sample that raised the flag
    assert any(s.state == JamStatus.STATE_JAM and s.header.stamp == s.jam_stamp for s in status)


def test_without_the_message_package_the_flag_and_diagnostics_still_come(client, monkeypatch, tmp_path):
    """Where eha_fdd_interfaces is not built (tools/bootstrap.py on a machine without a C compiler), the
    evaluator publishes no eha_fdd/jam_status, and still gives the jam flag and its /diagnostics.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Header

    from eha_fdd import contract
    from eha_fdd.ros.common import LATCHED_QOS, STATUS_QOS

    shadow = tmp_path / "eha_fdd_interfaces"     # first on the node's path: the package does not import
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise ImportError('eha_fdd_interfaces: not built (test)')\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    node, start = client
    start("evaluator", {"detection.warmup_s": 0.0, "detection.method": "thesis"})
    jam_stamp, diag = [], []
    node.create_subscription(Header, contract.JAM_STAMP.name, jam_stamp.append, LATCHED_QOS)
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                             lambda m: diag.extend(s for s in m.status if s.name == "/evaluator: jam"), STATUS_QOS)
    feed = DisturbanceFeed(node)
    assert spin_until(node, lambda: feed.pub.get_subscription_count() > 0, 20.0)
    feed(400, 1e6, 1e-3)
    assert spin_until(node, lambda: jam_stamp and diag
                      and {kv.key: kv.value for kv in diag[-1].values}["jam"] == "True", 30.0)
    assert node.count_publishers(contract.JAM_STATUS.name) == 0
    assert node.count_publishers(contract.JAM.name) == 1
