"""The interface contract as data: every topic's name, type, field, unit and QoS, the input order.

``../shared/notes/interface-contract.md`` (v1) is what a rig, a recording and an external tool rely
on; this module is its one copy in code. Nodes, recordings, record/play, annotate and the Foxglove
bridge read their topics from here, and the README's topic table is checked against
``topic_table()`` by a test. No ROS import: QoS is plain data, ``ros.common.qos_profile`` makes the
rclpy profile.

Names are relative (``eha/position``): a node's namespace moves them all; a recording stores them
absolute (``Topic.path``, ``/eha/position``). ``/diagnostics`` and ``/clock`` are absolute by ROS convention.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Qos:
    """What ``rclpy.qos.QoSProfile`` needs: keep-last ``depth``, reliability, durability."""

    depth: int
    reliable: bool = True
    transient_local: bool = False


# the 1 kHz signals: 1 s of history lets a stream survive a busy CPU (issue 4: depth 100 lost samples)
SIGNAL_QOS = Qos(depth=1000)
# what the detector subscribes the rig's topics with: best effort matches reliable publishers and the
# best-effort ones of REP 2003 sensor drivers (qos_profile_sensor_data), which a reliable one never hears
INPUT_QOS = Qos(depth=1000, reliable=False)
# the jam decision and the bench's lock: late joiners see the last value (contract: depth 1)
LATCHED_QOS = Qos(depth=1, transient_local=True)
STATUS_QOS = Qos(depth=10)
# /clock: what rclpy's and rclcpp's time sources subscribe with (rclcpp::ClockQoS: best effort, depth 1)
CLOCK_QOS = Qos(depth=1, reliable=False)


@dataclass(frozen=True)
class Topic:
    """One topic of the contract. ``field`` is the message path of its value; a JointState array
    field means its element 0 (the contract's one-joint messages).
    """

    name: str
    msgtype: str
    field: str
    unit: str
    meaning: str
    publisher: str
    qos: Qos = SIGNAL_QOS

    @property
    def path(self) -> str:
        """The absolute name, as a recording holds it."""
        return self.name if self.name.startswith("/") else "/" + self.name


JOINT_STATE = "sensor_msgs/msg/JointState"
FLUID_PRESSURE = "sensor_msgs/msg/FluidPressure"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
BOOL = "std_msgs/msg/Bool"
HEADER = "std_msgs/msg/Header"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"
JAM_STATUS_MSG = "eha_fdd_interfaces/msg/JamStatus"   # the project's message (interfaces/eha_fdd_interfaces)

# --- inputs: the four required topics, in the order of a sample (``core.pipeline.Estimator.step``) ---
TORQUE = Topic("eha/torque_command", JOINT_STATE, "effort", "N*m", "servo-motor torque command", "rig / bench")
POSITION = Topic("eha/position", JOINT_STATE, "position", "m", "measured piston position", "rig / bench")
SPEED = Topic("eha/motor_speed", JOINT_STATE, "velocity", "rad/s", "measured servo-motor speed", "rig / bench")
REFERENCE = Topic("eha/position_reference", JOINT_STATE, "position", "m", "commanded piston position",
                  "rig / bench")
INPUTS = (TORQUE, POSITION, SPEED, REFERENCE)
# the same order as ``core.params.PlausibilityParams.bounds`` names the parts
INPUT_PARTS = ("torque", "position", "speed", "reference")

LOAD_FORCE = Topic("eha/load_force", WRENCH_STAMPED, "wrench.force.x", "N",
                   "load-cell force, for evaluation only (the detector never needs it)", "rig / bench")
# optional: EHA chamber pressures (pressure feedback, Section 5.1.3), in the order a, b
PRESSURES = (Topic("eha/pressure_a", FLUID_PRESSURE, "fluid_pressure", "Pa", "EHA piston-side chamber pressure",
                   "rig / bench"),
             Topic("eha/pressure_b", FLUID_PRESSURE, "fluid_pressure", "Pa", "EHA rod-side chamber pressure",
                   "rig / bench"))
# optional: the load simulator, in the order of ``core.pipeline.LoadSimEstimator.step``
LOAD_SIM = (Topic("load_sim/valve_command", JOINT_STATE, "effort", "1", "load-simulator servo-valve command, -1..1",
                  "rig / bench"),
            Topic("load_sim/position", JOINT_STATE, "position", "m",
                  "load-simulator piston position on the EHA's axis (positive = EHA extension)", "rig / bench"),
            Topic("load_sim/pressure_a", FLUID_PRESSURE, "fluid_pressure", "Pa", "load-simulator chamber a pressure",
                  "rig / bench"),
            Topic("load_sim/pressure_b", FLUID_PRESSURE, "fluid_pressure", "Pa", "load-simulator chamber b pressure",
                  "rig / bench"))

# --- outputs ---
FRAME_ID = "eha"   # header.frame_id of the detector's and evaluator's per-sample outputs
# One message per sample carries what the evaluator needs (issue 18: three per sample cost the
# detector most of its CPU): the contract's force.x, then the residuals in the fields the contract
# leaves unused. (field, core.pipeline.Estimate field, unit, meaning), in the order of the message.
DISTURBANCE_FIELDS = (
    ("wrench.force.x", "disturbance_n", "N", "estimated disturbance force"),
    ("wrench.force.y", "rate_n_per_s", "N/s", "disturbance rate"),
    ("wrench.force.z", "abs_error_m", "m", "abs(reference - position)"),
    ("wrench.torque.x", "flow_mismatch_m_per_s", "m/s", "pump/rod flow mismatch"),
    ("wrench.torque.y", "stall_travel_m", "m", "reference travel since the rod last moved (method stall)"),
    ("wrench.torque.z", "stall_push_n", "N", "push: disturbance change over the force window towards the reference"),
)
# The methods need more residuals than five fields hold, so the torque fields depend on the
# detector's method, and header.frame_id names the layout a message carries: the evaluator maps the fields by
# it and refuses (ERROR, no decision) a layout that lacks its method's inputs or that it does not
# know, so a detector and an evaluator set for different methods never give a flag from the wrong
# quantity. frame_id -> the message's fields, as DISTURBANCE_FIELDS. (Up to session 7 'eha/demand_push'
# carried |e| where the scaled push is now: the new name makes an old detector's layout refused, not misread.)
DISTURBANCE_LAYOUTS = {
    FRAME_ID: DISTURBANCE_FIELDS,
    FRAME_ID + "/demand_push_scaled": DISTURBANCE_FIELDS[:-4] + (
        ("wrench.force.z", "demand_push_scaled", "1", "scaled demand push: demand push over cusum_scaled_window_s "
         "in units of its recent scale (core.residuals.PushScale; method cusum)"),
        ("wrench.torque.x", "demand_push_short_n", "N",
         "short demand push: disturbance change over cusum_short_window_s along the demand's change (method cusum)"),
        ("wrench.torque.y", "demand_push_long_n", "N",
         "long demand push: disturbance change over cusum_long_window_s along the demand's change (method cusum)"),
        ("wrench.torque.z", "demand_push_n", "N",
         "demand push: disturbance change over cusum_window_s along the demand's change (method cusum)")),
    # method stall_or_scaled: stall's layout with the scaled push where |e| is (which it does not use)
    FRAME_ID + "/stall_scaled": DISTURBANCE_FIELDS[:2] + (
        ("wrench.force.z", "demand_push_scaled", "1", "scaled demand push, as in 'eha/demand_push_scaled' "
         "(method stall_or_scaled)"),) + DISTURBANCE_FIELDS[3:],
}


def disturbance_layout(needed) -> str:
    """The frame_id of the first layout in ``DISTURBANCE_LAYOUTS`` that carries every Estimate field in
    ``needed`` (a method's inputs, ``core.pipeline.METHOD_INPUTS``).
    """
    return next(frame for frame, fields in DISTURBANCE_LAYOUTS.items()
                if set(needed) <= {name for _, name, _, _ in fields})


DISTURBANCE = Topic("eha_fdd/disturbance", WRENCH_STAMPED, "wrench.force.x", "N",
                    "estimated disturbance force, stamped with the input sample; also the evaluator's inputs: "
                    + ", ".join(f"{f.split('.', 1)[1]} = {m} [{u}]" for f, _, u, m in DISTURBANCE_FIELDS[1:])
                    + f" (header.frame_id '{FRAME_ID}'); with frame_id "
                    + "; ".join(f"'{frame}' " + ", ".join(f"{f.split('.', 1)[1]} = {m} [{u}]" for f, _, u, m in
                                                          (x for x in fields if x not in DISTURBANCE_FIELDS))
                                for frame, fields in DISTURBANCE_LAYOUTS.items() if frame != FRAME_ID),
                    "detector")
LOAD_SIM_FORCE = Topic("eha_fdd/load_sim_force", WRENCH_STAMPED, "wrench.force.x", "N",
                       "the load simulator's estimated force (Section 5.1.1 observer; load_sim_observer.enabled)",
                       "detector")
INDICATORS = Topic("eha_fdd/indicators", VECTOR3_STAMPED, "vector", "(N/s)^2, m, m/s",
                   "x = variance of the rate, y = moving average abs(e), z = RMS flow mismatch; for viewing: "
                   "every service.indicator_decimation-th sample", "evaluator")
JAM = Topic("eha_fdd/jam", BOOL, "data", "-", "the jam decision, on every change and every second", "evaluator",
            LATCHED_QOS)
JAM_STAMP = Topic("eha_fdd/jam_stamp", HEADER, "stamp", "s",
                  "input stamp of the sample that raised the jam flag (frame_id: the method); on every rise",
                  "evaluator", LATCHED_QOS)
JAM_STATUS = Topic("eha_fdd/jam_status", JAM_STATUS_MSG, "state", "-",
                   "the decision stamped with its last sample: state (0 warming up, 1 ok, 2 suspect, 3 jam, "
                   "4 stale), latched, jam_stamp, method, the two indicators it ANDs and their thresholds, margin, "
                   "samples, dropped; with every status and on every rise", "evaluator", LATCHED_QOS)
DIAGNOSTICS = Topic("/diagnostics", DIAGNOSTIC_ARRAY, "status", "-",
                    "OK / WARN / ERROR (jam) / STALE per node task, values as key/values", "all nodes", STATUS_QOS)
LOCKED = Topic("bench/locked", BOOL, "data", "-", "ground truth of the bench's lock", "bench", LATCHED_QOS)
SIM_CLOCK = Topic("/clock", CLOCK, "clock", "s",
                  "the stamp of the bench's newest sample, at live.clock_hz (live.publish_clock): the time of nodes "
                  "run with use_sim_time", "bench", CLOCK_QOS)

# what the detector publishes per sample, and what the annotated recordings and the live view carry
DETECTOR_OUTPUTS = (DISTURBANCE,)
REPLAY_OUTPUTS = (*DETECTOR_OUTPUTS, INDICATORS, JAM)
# every topic of the contract and the project, in the README's order
ALL = (*INPUTS, LOAD_FORCE, *PRESSURES, *LOAD_SIM, *DETECTOR_OUTPUTS, LOAD_SIM_FORCE, INDICATORS, JAM, JAM_STAMP,
       JAM_STATUS, DIAGNOSTICS, LOCKED, SIM_CLOCK)

# node names: the sections of a parameter file (``node: ros__parameters:``) the project reads
NODES = ("detector", "evaluator", "bench")


def by_path(topics=ALL) -> dict[str, Topic]:
    """Absolute name -> Topic."""
    return {t.path: t for t in topics}


def topic_table() -> str:
    """The README's topic table (Markdown), from the definitions above."""
    rows = ["| topic | type | by | field | unit | content |", "|---|---|---|---|---|---|"]
    for t in ALL:
        qos = ""
        if t.qos.transient_local:
            qos = f" (reliable, transient_local, depth {t.qos.depth})"
        elif not t.qos.reliable:
            qos = f" (best effort, depth {t.qos.depth})"
        field = f"{t.field}[0]" if t.msgtype == JOINT_STATE else t.field
        rows.append(f"| `{t.name}` | `{t.msgtype.replace('/msg/', '/')}`{qos} | {t.publisher} | `{field}` | {t.unit} "
                    f"| {t.meaning} |")
    return "\n".join(rows) + "\n"
