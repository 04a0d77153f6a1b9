"""Managed nodes driven as a lifecycle manager drives them (lifecycle_msgs services from a client node),
and time: the timers without /clock under use_sim_time, and the nodes on the bench's /clock.
"""
import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import DisturbanceFeed, call_service, dds_domain, ros_client, spin_until  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rcl_interfaces.msg import Log, Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool, Header  # noqa: E402

from eha_fdd import contract  # noqa: E402
from eha_fdd.core.params import DetectorParams  # noqa: E402
from eha_fdd.ros.common import LATCHED_QOS, SENSOR_QOS, STATUS_QOS, qos_profile, set_stamp  # noqa: E402
from eha_fdd.ros.run import BY_NAME, time_overrides  # noqa: E402


@pytest.fixture
def ros(monkeypatch):
    yield from ros_client(monkeypatch, dds_domain(68), "lifecycle_manager")


class Managed:
    """A lifecycle manager's view of one node: its state and transitions through the standard services,
    the error lines it logs on /rosout.
    """

    def __init__(self, client, name: str):
        self.client, self.name = client, name
        self.change = client.create_client(ChangeState, f"{name}/change_state")
        self.get = client.create_client(GetState, f"{name}/get_state")
        self.set = client.create_client(SetParameters, f"{name}/set_parameters")
        self.errors = []
        client.create_subscription(Log, "/rosout", self._on_log, QoSProfile(depth=100,
                                                                            reliability=ReliabilityPolicy.RELIABLE))

    def _on_log(self, msg: Log) -> None:
        if msg.name == self.name and msg.level >= Log.ERROR:
            self.errors.append(msg.msg)

    def state(self) -> str:
        return call_service(self.client, self.get, GetState.Request(), attempts=3).current_state.label

    def transition(self, transition_id: int) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition_id))
        return call_service(self.client, self.change, request).success

    def set_parameters(self, *parameters: Parameter) -> list:
        request = SetParameters.Request(parameters=list(parameters))
        return call_service(self.client, self.set, request, attempts=3).results


def _param(name: str, value) -> Parameter:
    if isinstance(value, list):
        return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                                         double_array_value=value))
    if isinstance(value, int):
        return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value))
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))


def _level(status) -> int:
    return status.level[0] if isinstance(status.level, bytes) else status.level


def test_evaluator_under_a_lifecycle_manager(ros):
    """A bad value fails configure (the node stays up, unconfigured) with its reason on /rosout; fixed, it
    configures; inactive it neither publishes nor takes samples; deactivate and activate keep the latch,
    cleanup drops it; shutdown ends the process.
    """
    node, start = ros
    proc = start("evaluator", {"service.autostart": False, "detection.warmup_s": 0.0, "detection.method": "thesis",
                               "detection.variance_window": 1})   # below the declared range [2, ...]
    evaluator = Managed(node, "evaluator")
    jam, statuses = [], []
    node.create_subscription(Bool, contract.JAM.name, lambda m: jam.append(m.data), LATCHED_QOS)
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                             lambda m: statuses.extend(s for s in m.status if s.name == "/evaluator: jam"), STATUS_QOS)
    assert evaluator.state() == "unconfigured"

    assert not evaluator.transition(Transition.TRANSITION_CONFIGURE)
    assert spin_until(node, lambda: evaluator.errors, 10.0)
    assert "detection.variance_window" in evaluator.errors[0] and "\n" not in evaluator.errors[0]
    assert evaluator.state() == "unconfigured" and proc.poll() is None

    [result] = evaluator.set_parameters(_param("detection.variance_window", 200))
    assert result.successful, result.reason
    assert evaluator.transition(Transition.TRANSITION_CONFIGURE)
    assert evaluator.state() == "inactive"

    feed = DisturbanceFeed(node)
    assert spin_until(node, lambda: feed.pub.get_subscription_count() > 0, 20.0)
    feed(400, 1e6, 1e-3)          # a jam's inputs, while inactive: not taken
    spin_until(node, lambda: False, 1.0)
    assert jam == [] and statuses == []

    assert evaluator.transition(Transition.TRANSITION_ACTIVATE)
    assert spin_until(node, lambda: jam and statuses, 10.0)
    assert set(jam) == {False} and {kv.key: kv.value for kv in statuses[-1].values}["samples"] == "0"
    feed(400, 1e6, 1e-3)          # variance 1e12 >> 5.6e8, error 1 mm >> 0.098 mm
    assert spin_until(node, lambda: jam[-1] is True, 10.0)

    assert evaluator.transition(Transition.TRANSITION_DEACTIVATE) and evaluator.state() == "inactive"
    seen = len(jam)
    assert evaluator.transition(Transition.TRANSITION_ACTIVATE)
    assert spin_until(node, lambda: len(jam) > seen, 10.0) and jam[seen] is True    # the latch kept

    assert evaluator.transition(Transition.TRANSITION_DEACTIVATE)
    assert evaluator.transition(Transition.TRANSITION_CLEANUP) and evaluator.state() == "unconfigured"
    seen = len(jam)
    assert evaluator.transition(Transition.TRANSITION_CONFIGURE)
    assert evaluator.transition(Transition.TRANSITION_ACTIVATE)
    assert spin_until(node, lambda: len(jam) > seen, 10.0) and jam[seen] is False   # a new latch

    assert evaluator.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert proc.wait(timeout=30) == 0


def test_detector_refuses_an_observer_it_cannot_place_until_fixed(ros):
    """The design error of configure is the transition's failure, not the end of the process; with
    the poles set back the detector configures, and publishes estimates only once active.
    """
    node, start = ros
    proc = start("detector", {"service.autostart": False, "observer.augmented_poles_re": [-100.0] * 5,
                              "observer.augmented_poles_im": [0.0] * 5})
    detector = Managed(node, "detector")
    assert not detector.transition(Transition.TRANSITION_CONFIGURE)
    assert spin_until(node, lambda: detector.errors, 10.0)
    assert "observer.augmented_poles_re" in detector.errors[0] and detector.state() == "unconfigured"
    assert proc.poll() is None

    observer = DetectorParams().observer
    results = detector.set_parameters(_param("observer.augmented_poles_re", observer.augmented_poles_re),
                                      _param("observer.augmented_poles_im", observer.augmented_poles_im))
    assert all(r.successful for r in results), results
    assert detector.transition(Transition.TRANSITION_CONFIGURE) and detector.state() == "inactive"

    out = []
    node.create_subscription(WrenchStamped, contract.DISTURBANCE.name, out.append, SENSOR_QOS)
    pubs = [node.create_publisher(JointState, t.name, SENSOR_QOS) for t in contract.INPUTS]
    assert spin_until(node, lambda: all(p.get_subscription_count() for p in pubs), 20.0)

    def send(first_ms: int, n: int) -> None:
        for k in range(first_ms, first_ms + n):
            for pub, topic in zip(pubs, contract.INPUTS):
                msg = JointState(name=["eha"])
                set_stamp(msg.header, k * 1_000_000)
                setattr(msg, topic.field, [0.1 if topic.field == "position" else 0.0])
                pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0.0)

    send(1, 100)
    spin_until(node, lambda: False, 1.0)
    assert out == []                          # inactive: nothing processed, nothing published
    assert detector.transition(Transition.TRANSITION_ACTIVATE)
    send(1000, 100)
    assert spin_until(node, lambda: len(out) >= 99, 10.0)


def test_timers_run_with_sim_time_and_no_clock(ros):
    """use_sim_time without /clock: ROS time stands at 0 (the status is stamped so), yet the evaluator
    reports its status and republishes the jam flag on the steady clock.
    """
    node, start = ros
    start("evaluator", {"use_sim_time": True})
    jam, statuses = [], []
    node.create_subscription(Bool, contract.JAM.name, lambda m: jam.append(m.data), LATCHED_QOS)
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                             lambda m: statuses.extend((m.header.stamp, s) for s in m.status
                                                       if s.name == "/evaluator: jam"), STATUS_QOS)
    assert spin_until(node, lambda: len(jam) >= 3 and len(statuses) >= 2, 30.0), (jam, len(statuses))
    assert all(stamp.sec == 0 and stamp.nanosec == 0 for stamp, _ in statuses)
    assert _level(statuses[-1][1]) == 3    # STALE: no residuals, but reported


def _seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_nodes_follow_the_bench_clock(ros):
    """The bench with live.publish_clock, the detector and evaluator with use_sim_time (as the launch file's
    use_sim_time:=true sets them): /clock carries the bench's stamps, the jam is decided from its samples,
    the jam flag comes every second after it, and every node stamps /diagnostics with the bench's time,
    not the wall clock's (about 1.8e9 s) nor 0 (no /clock).
    """
    node, start = ros
    for name in ("evaluator", "detector"):
        start(name, time_overrides(BY_NAME[name], True))
    start("bench", {**time_overrides(BY_NAME["bench"], True), "scenario.reference": "sine",
                    "scenario.amplitude_m": 0.5e-3, "scenario.frequency_hz": 1.0, "scenario.load_n": 4000.0,
                    "scenario.position_m": 0.05, "scenario.jam_s": 20.5})
    clock, jam, jam_stamp, stamps = [], [], [], {}
    node.create_subscription(Clock, contract.SIM_CLOCK.name, lambda m: clock.append(_seconds(m.clock)),
                             qos_profile(contract.SIM_CLOCK.qos))
    node.create_subscription(Bool, contract.JAM.name, lambda m: jam.append(m.data), LATCHED_QOS)
    node.create_subscription(Header, contract.JAM_STAMP.name, lambda m: jam_stamp.append(_seconds(m.stamp)),
                             LATCHED_QOS)
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                             lambda m: stamps.update({s.name: _seconds(m.header.stamp) for s in m.status}),
                             STATUS_QOS)
    tasks = {"/bench: timer", "/detector: inputs", "/evaluator: jam"}
    assert spin_until(node, lambda: jam_stamp and jam.count(True) >= 3 and tasks <= set(stamps), 90.0), \
        (jam_stamp, jam, stamps)
    assert 17.0 <= clock[0] and clock == sorted(clock)
    assert 20.5 < jam_stamp[0] < 21.5
    for task in tasks:
        assert 17.0 <= stamps[task] <= clock[-1], (task, stamps[task], clock[-1])
