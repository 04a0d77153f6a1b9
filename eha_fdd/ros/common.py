"""What the three nodes share: the managed-node states, parameters declared from the dataclass tree, QoS,
stamps, entry.
"""
from __future__ import annotations

import dataclasses
import math
import signal
import sys
import traceback
from pathlib import Path
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy, \
    qos_policy_name_from_kind
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from .. import contract
from ..core.spec import ParameterError, check_value, from_dict, iter_fields, unflatten


def qos_profile(qos: contract.Qos, depth: int | None = None) -> QoSProfile:
    """The rclpy profile of a contract QoS (``depth`` overrides its history depth)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth if depth is None else depth,
                      reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.transient_local else DurabilityPolicy.VOLATILE)


def sensor_qos(depth: int | None = None) -> QoSProfile:
    """The 1 kHz signal topics (``contract.SIGNAL_QOS``), with ``service.qos_depth`` as depth."""
    return qos_profile(contract.SIGNAL_QOS, depth)


def input_qos(depth: int | None = None) -> QoSProfile:
    """The subscriptions of the rig's topics (``contract.INPUT_QOS``, best effort)."""
    return qos_profile(contract.INPUT_QOS, depth)


SENSOR_QOS = sensor_qos()
LATCHED_QOS = qos_profile(contract.LATCHED_QOS)
STATUS_QOS = qos_profile(contract.STATUS_QOS)

# what a parameter file may set per topic (qos_overrides./topic.publisher|subscription.<policy>)
QOS_OVERRIDES = QoSOverridingOptions([QoSPolicyKind.RELIABILITY, QoSPolicyKind.DEPTH, QoSPolicyKind.HISTORY,
                                      QoSPolicyKind.DURABILITY])


def _own(qos: QoSProfile) -> QoSProfile:
    """A profile of the same policies for one endpoint: rclpy writes the qos_overrides into the profile
    it is given, and the module's profiles are shared by every topic (the project sets only these four).
    """
    return QoSProfile(history=qos.history, depth=qos.depth, reliability=qos.reliability, durability=qos.durability)


class QosEndpoints:
    """A node's topics with ``qos_overrides`` from its parameters (rclpy ``QoSOverridingOptions``) and
    their incompatible-QoS events kept for its /diagnostics (``warnings``): a publisher or subscriber
    the other side can never match (a reliable subscription to a best-effort publisher) would otherwise
    only be silent.
    """

    def __init__(self, node):
        self.node = node
        self.incompatible: dict[tuple[str, str], tuple[str, int]] = {}   # (topic, side) -> (policy, count)

    def _event(self, topic: str, side: str):
        def on_incompatible(info) -> None:
            policy = qos_policy_name_from_kind(info.last_policy_kind)
            self.incompatible[(topic, side)] = (policy, int(info.total_count))
            self.node.get_logger().warning(f"incompatible QoS on {topic} ({side}): {policy}")
        return on_incompatible

    def subscription(self, msg_type, topic: str, callback, qos: QoSProfile, raw: bool = False):
        name = self.node.resolve_topic_name(topic)
        return self.node.create_subscription(
            msg_type, topic, callback, _own(qos), raw=raw, qos_overriding_options=QOS_OVERRIDES,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._event(name, "subscription")))

    def publisher(self, msg_type, topic: str, qos: QoSProfile):
        """A LifecyclePublisher: it publishes only while the node is active."""
        name = self.node.resolve_topic_name(topic)
        return self.node.create_lifecycle_publisher(
            msg_type, topic, _own(qos), qos_overriding_options=QOS_OVERRIDES,
            event_callbacks=PublisherEventCallbacks(incompatible_qos=self._event(name, "publisher")))

    def publish_status(self, publisher, hardware_id: str) -> None:
        """The node's "qos" diagnostics task: WARN naming each topic and side that has had an
        incompatible-QoS event and the policy (kept: that endpoint stays unmatched until one side
        restarts with a compatible profile), OK otherwise. A task of its own, so that STALE inputs
        (what a mismatch causes) cannot hide it.
        """
        warnings = [f"incompatible QoS on {topic} ({side}): {policy}"
                    for (topic, side), (policy, _) in sorted(self.incompatible.items())]
        level = DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK
        publish_status(self.node, publisher, "qos", hardware_id, level,
                       "; ".join(warnings) or "all endpoints compatible",
                       [(f"{topic} ({side})", f"{policy}, {count} events")
                        for (topic, side), (policy, count) in sorted(self.incompatible.items())])


def drain(subscription, limit: int):
    """What has arrived on ``subscription`` beyond the message being handled, taken now (at most
    ``limit``): processing a backlog as one block is cheaper than message by message. The events
    executor then finds those messages gone and skips them.
    """
    out = []
    with subscription.handle:
        while len(out) < limit:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
            if taken is None:
                break
            out.append(taken[0])
    return out


def set_stamp(header, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), 1_000_000_000)


def _descriptor(name: str, f: dataclasses.Field) -> ParameterDescriptor:
    m = f.metadata
    bounds = ""
    if m.get("low") is not None or m.get("high") is not None:
        lo = "(" if m.get("low_open") else "["
        hi = ")" if m.get("high_open") else "]"
        bounds = f" range {lo}{m.get('low', '-inf')}, {m.get('high', 'inf')}{hi}"
    if m.get("choices"):
        bounds = f" one of {list(m['choices'])}"
    d = ParameterDescriptor(name=name, description=f"{m['description']} [{m['unit']}] ({m['source']})",
                            additional_constraints=bounds.strip())
    low, high = m.get("low"), m.get("high")
    # ROS 2 ranges are closed and need both ends; open bounds are enforced by check_value
    if low is not None and high is not None and f.type in ("int", int):
        d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
    elif low is not None and high is not None and f.type in ("float", float):
        d.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    return d


def _plain(value):
    return value.tolist() if hasattr(value, "tolist") else value  # array.array for double arrays


class ParameterBinding:
    """Declares every leaf of ``sections`` (name -> dataclass instance) on ``node`` with a
    descriptor, reads them back into dataclasses at configure (``configure``), and validates changes.

    Declaring never fails: an override rclpy refuses (wrong type, outside the descriptor's range) leaves
    the default declared and is kept as the reason ``configure`` fails with, until that parameter is set,
    so that a lifecycle manager can fix it and configure again.
    ``on_change(new_sections)`` is called with the rebuilt objects after a change passes
    field validation; it may raise ParameterError to reject it (the old values stay).
    While configured, a parameter may change where its declaration lists ``role`` (the node's part:
    detector, evaluator, bench) as ``mutable`` (``core.spec.spec``); unconfigured, any may.
    """

    def __init__(self, node, role: str, sections: dict, on_change: Callable[[dict], None] | None = None):
        self.node = node
        self.types = {name: type(obj) for name, obj in sections.items()}
        self.fields = {}
        self.rejected: dict[str, str] = {}   # parameter -> why rclpy refused its override
        for section, obj in sections.items():
            for name, f, value in iter_fields(obj, section + "."):
                self.fields[name] = f
                try:
                    node.declare_parameter(name, value, _descriptor(name, f))
                except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                    self.rejected[name] = f"parameter '{name}': {str(exc).splitlines()[0]}"
                    node.declare_parameter(name, value, _descriptor(name, f), ignore_override=True)
        self.values: dict | None = None   # the dataclasses while configured
        self.on_change = on_change
        self.role = role
        node.add_on_set_parameters_callback(self._on_set)

    def configure(self) -> dict:
        """Every parameter read and checked into its dataclass (ParameterError on the first bad one)."""
        for reason in self.rejected.values():
            raise ParameterError(reason)
        self.values = self._read({n: self._value(n) for n in self.fields})
        return self.values

    def _value(self, name: str):
        return _plain(self.node.get_parameter(name).value)

    def _read(self, flat: dict) -> dict:
        for name, value in flat.items():
            check_value(name, self.fields[name], value)
        nested = unflatten(flat)
        return {s: from_dict(cls, nested.get(s, {}), s + ".") for s, cls in self.types.items()}

    def _on_set(self, params) -> SetParametersResult:
        try:
            ours = [p for p in params if p.name in self.fields]
            if self.values is None:   # unconfigured: each value checked now, the whole set at configure
                for p in ours:
                    check_value(p.name, self.fields[p.name], _plain(p.value))
                for p in ours:
                    self.rejected.pop(p.name, None)
                return SetParametersResult(successful=True)
            flat = {n: self._value(n) for n in self.fields}
            for p in ours:
                if self.role not in self.fields[p.name].metadata["mutable"]:
                    raise ParameterError(f"parameter '{p.name}': cannot change while configured (clean up the "
                                         f"node first, or restart the node)")
                flat[p.name] = _plain(p.value)
            new = self._read(flat)
            if self.on_change is not None:
                self.on_change(new)
            self.values = new
            return SetParametersResult(successful=True)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))


def interfaces_installed() -> bool:
    """Whether the message package eha_fdd_interfaces (``contract.JAM_STATUS_MSG``) is importable. A colcon or
    ROS install always has it; tools/bootstrap.py builds it only where it finds a C and a C++ compiler.
    Without it eha_fdd/jam_status is not published, recorded or bridged, and its fields stay in the
    evaluator's /diagnostics key/values.
    """
    try:
        import eha_fdd_interfaces.msg  # noqa: F401
    except ImportError:
        return False
    return True


def available(msgtype: str) -> bool:
    """Whether messages of ``msgtype`` (pkg/msg/Name) can be made here: all but the project's own package's
    where it is not built (``interfaces_installed``).
    """
    return not msgtype.startswith("eha_fdd_interfaces/") or interfaces_installed()


def with_interfaces(store):
    """``store`` (a rosbags typestore) with the messages of eha_fdd_interfaces (``contract.JAM_STATUS_MSG``),
    read from the .msg files that package installs in share/ of its prefix, whose lib/pythonX.Y/site-packages
    holds its module (a colcon install, a ROS install, the venv): recordings and the Foxglove bridge then
    carry them as any other message. Unchanged where the package is not installed.
    """
    if not interfaces_installed():
        return store
    import eha_fdd_interfaces
    from rosbags.typesys import get_types_from_msg

    package = Path(eha_fdd_interfaces.__file__).parent
    share = package.parents[3] / "share" / package.name / "msg"
    types = {}
    for path in sorted(share.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{package.name}/msg/{path.stem}"))
    if not types:
        raise FileNotFoundError(f"{share}: no message definitions of {package.name} installed")
    store.register(types)
    return store


def publish_status(node, publisher, task: str, hardware_id: str, level, message: str, values) -> None:
    """One diagnostics task (summary level + message, then key/values), as the diagnostics
    package structures them; the status name is the node's full name and the task.
    """
    status = DiagnosticStatus(name=f"{node.get_fully_qualified_name()}: {task}", hardware_id=hardware_id,
                              level=level, message=message,
                              values=[KeyValue(key=k, value=v) for k, v in values])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = node.get_clock().now().to_msg()
    publisher.publish(msg)


class ManagedNode(LifecycleNode):
    """A node with the ROS 2 managed-node states (rclpy ``LifecycleNode``), brought up by a lifecycle
    manager through ``lifecycle_msgs/srv/ChangeState`` or, with ``service.autostart`` (default), by
    itself at start-up.

    Parameters are declared at construction, so that a manager can set them while unconfigured.
    *configure* reads and checks them and calls ``build(values)``: the core, topics, services and
    timers; a bad value fails the transition with its one-line reason (logged, and ``failure``) and
    the node stays unconfigured. *activate* enables the publishers (``LifecyclePublisher``), starts
    the timers and sets ``active``, which the input callbacks check; *deactivate* undoes that and
    keeps the core's state; *cleanup* destroys what ``build`` made (the next configure builds a new
    core); *shutdown* cleans up and sets ``finished``, on which ``run_node`` returns.
    """

    def __init__(self, name: str, role: str, sections: dict):
        super().__init__(name)
        self.params = ParameterBinding(self, role, sections, on_change=self.on_change)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.active = self.finished = False
        self.failure: str | None = None   # why the last configure failed
        self.hardware_id = ""
        self._built: list = []
        self._autostarting = bool(self.get_parameter("service.autostart").value)
        if self._autostarting:   # as without a manager: a bad parameter ends the process (run_node)
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ParameterError(self.failure or f"node '{name}': configure failed")
            self.trigger_activate()
            self._autostarting = False

    def build(self, values: dict) -> None:
        """Configure: the node's core, topics, services and timers from the checked parameters."""
        raise NotImplementedError

    def on_change(self, values: dict) -> None:
        """Apply parameters changed at run time that passed their checks (may raise ParameterError)."""

    def activated(self) -> None:
        """Called once active (the publishers live): what the node sends on activation."""

    def steady_timer(self, period_s: float, callback):
        """A timer on the steady clock, so that ``use_sim_time`` without /clock does not stop it; it runs
        while the node is active.
        """
        timer = self.create_timer(period_s, callback, clock=self.steady)
        timer.cancel()
        return timer

    def _entities(self) -> list:
        return [*self.publishers, *self.subscriptions, *self.services, *self.timers]

    def on_configure(self, state) -> TransitionCallbackReturn:
        before = {id(e) for e in self._entities()}
        result = TransitionCallbackReturn.SUCCESS
        try:
            values = self.params.configure()
            self.hardware_id = values["service"].hardware(self.get_namespace())
            self.qos = QosEndpoints(self)
            self.build(values)
            self.failure = None
        except ParameterError as exc:
            self.failure, result = str(exc), TransitionCallbackReturn.FAILURE
        except Exception:   # a bug, not a value: rclpy would swallow its traceback
            self.failure, result = traceback.format_exc(), TransitionCallbackReturn.ERROR
        self._built = [e for e in self._entities() if id(e) not in before]
        if result != TransitionCallbackReturn.SUCCESS:
            if not self._autostarting:   # run_node prints the one line
                self.get_logger().error(f"configure failed: {self.failure}")
            self._destroy_built()
            self.params.values = None
        return result

    def on_activate(self, state) -> TransitionCallbackReturn:
        result = super().on_activate(state)   # enables the LifecyclePublishers
        for timer in self._built:
            if isinstance(timer, Timer):
                timer.reset()
        self.active = True
        self.activated()
        return result

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.active = False
        for timer in self._built:
            if isinstance(timer, Timer):
                timer.cancel()
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._destroy_built()
        self.params.values = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self.active = False
        self._destroy_built()
        self.finished = True
        return TransitionCallbackReturn.SUCCESS

    def _destroy_built(self) -> None:
        for entity in self._built:
            if isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            elif isinstance(entity, Service):
                self.destroy_service(entity)
            elif isinstance(entity, Timer):
                self.destroy_timer(entity)
            else:   # build creates LifecyclePublishers only
                self.destroy_lifecycle_publisher(entity)
        self._built = []


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class StopFlag:
    """SIGINT/SIGTERM set a flag that a spin loop checks (rclpy's own handlers off): a signal arriving
    inside a callback or a take would otherwise surface as a traceback. Old handlers return on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signal: int | None = None
        self._old = {}

    def __enter__(self):
        for s in self.SIGNALS:
            self._old[s] = signal.signal(s, self._handler)
        return self

    def _handler(self, signum, _frame):
        self.signal = signum

    def __bool__(self) -> bool:
        return self.signal is not None

    def __exit__(self, *exc):
        for s, handler in self._old.items():
            signal.signal(s, handler)
        return False


def _remapped(ros: list[str], name: str) -> str | None:
    """The value of a ``-r [node:]name:=value`` remapping among the ROS arguments, if any."""
    for flag, rule in zip(ros, ros[1:]):
        lhs, _, rhs = rule.partition(":=")
        if flag in ("-r", "--remap") and lhs.rpartition(":")[2] == name:
            return rhs
    return None


def check_parameter_files(args: list[str]) -> None:
    """Each ``--params-file`` after ``--ros-args`` read with the loader of the command line, the sections
    for this process's namespace (``-r __ns:=``) included: rclpy ignores keys no node declares, so a
    misspelt parameter would otherwise pass unnoticed.
    """
    from .. import contract
    from ..io.param_file import load

    ros = args[args.index("--ros-args") + 1:] if "--ros-args" in args else []
    namespace = _remapped(ros, "__ns") or "/"
    renamed = _remapped(ros, "__node") or _remapped(ros, "__name")
    for flag, path in zip(ros, ros[1:]):
        if flag == "--params-file":
            load(path, namespace, contract.NODES + ((renamed,) if renamed else ()))


def make_executor(kind: str):
    """The rclpy executor named by ``service.executor``."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return MultiThreadedExecutor() if kind == "multi" else SingleThreadedExecutor()


def run_node(factory, args=None) -> int:
    """Entry point of a node: rclpy init, spin until SIGINT/SIGTERM (``StopFlag``), one-line
    errors, clean shutdown.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    args = list(args if args is not None else sys.argv)
    node = executor = None
    try:
        check_parameter_files(args)
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = factory()
        managed = isinstance(node, ManagedNode)   # the Foxglove bridge has no parameters: it spins singly
        executor = make_executor(node.get_parameter("service.executor").value if managed else "single")
        executor.add_node(node)
        with StopFlag() as stop:
            while not stop and not (managed and node.finished):   # finished: a manager's shutdown transition
                executor.spin_once(timeout_sec=0.1)
        return 0
    except ParameterError as exc:
        print(f"eha_fdd: {exc}", file=sys.stderr)
        return 2
    finally:
        if executor is not None:  # first: a multi-threaded executor's workers may still hold the node
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
