"""Input QoS of the live nodes (issue 18): a best-effort publisher (REP 2003's sensor data QoS) is
heard, ``qos_overrides`` from a parameter file take effect per topic, and an incompatible QoS on a
subscription or a publication is a /diagnostics WARN naming the topic and the policy.
"""
import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import dds_domain, ros_client, spin_until  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from eha_fdd import contract  # noqa: E402
from eha_fdd.ros.common import SENSOR_QOS, STATUS_QOS  # noqa: E402

DOMAIN = dds_domain(67)
START_NS = 17_000_000_000
# torque, position, speed, reference of every sample: at rest, 0.5 mm off the reference
SAMPLE = (0.0, 0.1, 0.0, 0.1005)


@pytest.fixture
def ros(monkeypatch):
    yield from ros_client(monkeypatch, DOMAIN)


def _publishers(node, qos):
    return [node.create_publisher(JointState, t.name, qos) for t in contract.INPUTS]


def _publish(pubs, k: int) -> None:
    for pub, topic, value in zip(pubs, contract.INPUTS, SAMPLE):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(START_NS + k * 1_000_000, 1_000_000_000)
        m.name = ["eha"]
        setattr(m, topic.field, [value])
        pub.publish(m)


def _qos_status(statuses: dict, node_name: str):
    return statuses.get(f"/{node_name}: qos")


def test_best_effort_publishers_samples_are_all_processed(ros):
    node, start = ros
    start("detector", {"detection.method": "stall"})   # the layout with |e| (the default's has the scaled push)
    got = {}
    node.create_subscription(WrenchStamped, contract.DISTURBANCE.name,
                             lambda m: got.setdefault(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m),
                             SENSOR_QOS)
    pubs = _publishers(node, qos_profile_sensor_data)
    assert spin_until(node, lambda: all(p.get_subscription_count() for p in pubs), 30.0)
    spin_until(node, lambda: False, 0.5)   # discovery settles on both sides
    n = 300
    for k in range(n):
        _publish(pubs, k)
        rclpy.spin_once(node, timeout_sec=0.002)   # paced: the test measures reception, not load
    assert spin_until(node, lambda: len(got) == n, 15.0), f"{len(got)} of {n} samples processed"
    assert sorted(got) == [START_NS + k * 1_000_000 for k in range(n)]
    # the disturbance message carries the evaluator's inputs: |reference - position| in force.z
    assert got[START_NS].header.frame_id == contract.FRAME_ID
    assert got[START_NS].wrench.force.z == pytest.approx(abs(SAMPLE[3] - SAMPLE[1]), rel=1e-12)


def test_qos_overrides_take_effect_and_an_incompatible_qos_is_a_warning(ros, tmp_path):
    node, start = ros
    params = tmp_path / "qos.yaml"
    params.write_text("/**:\n  ros__parameters:\n    use_sim_time: false\n    qos_overrides:\n"
                      "      /eha/position:\n        subscription:\n          reliability: reliable\n"
                      "          depth: 50\n    service:\n      status_period_s: 0.2\n")
    start("detector", params_file=params)
    statuses = {}

    def on_diag(msg):
        for s in msg.status:
            level = s.level[0] if isinstance(s.level, bytes) else s.level
            statuses[s.name] = (level, s.message)
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, on_diag, STATUS_QOS)
    pubs = _publishers(node, qos_profile_sensor_data)     # best effort: the overridden reliable one never matches
    # and a subscriber asking for transient_local, which the detector's volatile publication cannot offer
    node.create_subscription(WrenchStamped, contract.DISTURBANCE.name, lambda m: None,
                             QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def warned():
        s = _qos_status(statuses, "detector")
        return s is not None and "/eha/position (subscription): RELIABILITY" in s[1] and \
            "/eha_fdd/disturbance (publisher): DURABILITY" in s[1]
    assert spin_until(node, warned, 30.0), statuses
    level, message = _qos_status(statuses, "detector")
    assert level == DiagnosticStatus.WARN[0]   # uint8 constants are bytes in rclpy
    # per topic: the other inputs match
    assert pubs[1].get_subscription_count() == 0 and all(pubs[k].get_subscription_count() for k in (0, 2, 3))
    assert "motor_speed" not in message and "torque_command" not in message
    client = node.create_client(GetParameters, "detector/get_parameters")
    assert client.wait_for_service(timeout_sec=15.0)
    future = client.call_async(GetParameters.Request(names=["qos_overrides./eha/position.subscription.reliability",
                                                            "qos_overrides./eha/position.subscription.depth"]))
    assert spin_until(node, future.done, 15.0)
    assert [future.result().values[0].string_value, future.result().values[1].integer_value] == ["reliable", 50]
