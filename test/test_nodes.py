"""The nodes as a user drives them: run-time parameters, latch reset, namespaces."""
import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import DisturbanceFeed, call_service, dds_domain, ros_client, spin_until as _spin_until  # noqa: E402

from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from eha_fdd.ros.common import LATCHED_QOS  # noqa: E402

DOMAIN = dds_domain(61)


@pytest.fixture
def ros(monkeypatch):
    yield from ros_client(monkeypatch, DOMAIN)


def _double(name, value):
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))


def test_runtime_threshold_change_reset_and_rejection(ros):
    node, start = ros
    start("evaluator", {"detection.warmup_s": 0.0, "detection.method": "thesis"})   # fed variance and |e|
    jam = []
    node.create_subscription(Bool, "eha_fdd/jam", lambda m: jam.append(m.data), LATCHED_QOS)
    feed = DisturbanceFeed(node)
    assert _spin_until(node, lambda: feed.pub.get_subscription_count() > 0 and jam, 20.0)
    feed(400, 1e6, 1e-3)             # variance 1e12 >> 5.6e8, error 1 mm >> 0.098 mm
    assert _spin_until(node, lambda: jam[-1] is True, 10.0)
    _spin_until(node, lambda: False, 1.0)     # let the evaluator work through the rest of the feed
    res = call_service(node, node.create_client(Trigger, "eha_fdd/reset"), Trigger.Request())
    assert res.success
    assert _spin_until(node, lambda: jam[-1] is False, 5.0)

    set_client = node.create_client(SetParameters, "evaluator/set_parameters")
    bad = call_service(node, set_client,
                       SetParameters.Request(parameters=[_double("detection.error_threshold_m", -1.0)]))
    assert not bad.results[0].successful and "detection.error_threshold_m" in bad.results[0].reason
    good = call_service(node, set_client, SetParameters.Request(
        parameters=[_double("detection.variance_threshold_n2_per_s2", 1e13)]))
    assert good.results[0].successful, good.results[0].reason
    get = call_service(node, node.create_client(GetParameters, "evaluator/get_parameters"),
                       GetParameters.Request(names=["detection.error_threshold_m",
                                                    "detection.variance_threshold_n2_per_s2"]))
    assert [v.double_value for v in get.values] == [9.8e-05, 1e13]   # rejected value left the old one
    feed(400, 1e6, 1e-3)             # same input, threshold now above it: no new jam
    _spin_until(node, lambda: False, 1.0)
    assert jam[-1] is False


def test_two_actuators_side_by_side_in_namespaces(ros):
    node, start = ros
    flags = {"/left": [], "/right": []}
    for ns in flags:
        node.create_subscription(Bool, f"{ns}/eha_fdd/jam", lambda m, ns=ns: flags[ns].append(m.data), LATCHED_QOS)
    common = {"scenario.reference": "sine", "scenario.amplitude_m": 0.5e-3, "scenario.frequency_hz": 1.0,
              "scenario.load_n": 4000.0, "live.wait_for_subscribers_s": 20.0}
    for ns, jam_s in (("/left", 20.3), ("/right", -1.0)):
        for name in ("evaluator", "detector"):
            start(name, namespace=ns)
        start("bench", dict(common, **{"scenario.jam_s": jam_s}), namespace=ns)
    assert _spin_until(node, lambda: True in flags["/left"], 60.0), flags
    _spin_until(node, lambda: False, 1.0)
    assert flags["/right"] and True not in flags["/right"], flags
