"""``eha-fdd run``: bench, detector and evaluator as three processes, plus a monitor that prints
the jam flag's changes and the nodes' last diagnostics. ``PROCESSES`` is the one list of an
actuator's processes: ``launch/eha_fdd.launch.py`` starts the same ones.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


@dataclass(frozen=True)
class Process:
    """One process of a live actuator."""

    executable: str             # the script in lib/eha_fdd (setup.py) and the module eha_fdd.ros.<executable>
    switch: str | None = None   # the launch argument that turns it on (None: always on)
    default_on: bool = True     # the switch's default
    parameters: bool = True     # takes the parameter file
    managed: bool = True        # a lifecycle node (common.ManagedNode), named as its executable
    clock: bool = False         # publishes /clock when the others run on it (use_sim_time)

    @property
    def module(self) -> str:
        return f"eha_fdd.ros.{self.executable}"


# in the order eha-fdd run starts them: the receivers first, the bench once they are up
PROCESSES = (Process("evaluator"), Process("detector"),
             Process("foxglove", switch="foxglove", default_on=False, parameters=False, managed=False),
             Process("bench", switch="bench", clock=True))
BY_NAME = {p.executable: p for p in PROCESSES}


def time_overrides(process: Process, use_sim_time) -> dict[str, object]:
    """The parameters ``use_sim_time`` (bool, or the launch file's substitution) sets on ``process``:
    use_sim_time itself, and /clock from the process that is the clock (live.publish_clock).
    """
    return {"use_sim_time": use_sim_time, **({"live.publish_clock": use_sim_time} if process.clock else {})}


def node_command(node: str, params_file: str | None, overrides: dict[str, object],
                 namespace: str | None = None, arguments: tuple[str, ...] = ()) -> list[str]:
    """The command line of process ``node`` (``PROCESSES``): its own ``arguments``, then --ros-args."""
    process = BY_NAME[node]
    cmd = [sys.executable, "-m", process.module, *arguments, "--ros-args"]
    if namespace:
        cmd += ["-r", f"__ns:={namespace}"]
    if params_file and process.parameters:
        cmd += ["--params-file", str(params_file)]
    for name, value in overrides.items():
        cmd += ["-p", f"{name}:={str(value).lower() if isinstance(value, bool) else value}"]
    return cmd


STARTUP_TIMEOUT_S = 60.0


def _check_alive(procs) -> None:
    for p in procs:
        if p.poll() is not None:
            raise RuntimeError(f"node process {p.args[2]} exited with status {p.returncode}")


def stop_processes(procs, sig: int, timeout_s: float) -> None:
    """Send ``sig`` to each process still running, then wait ``timeout_s`` for each; kill the rest."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()


def _final_statuses(executor, received: dict, timeout_s: float = 3.0) -> None:
    """Spin until every node has sent its status once more (they send one per
    ``service.status_period_s``), so the diagnostics returned describe the end of the run.
    """
    end = time.monotonic()
    while any(t < end for t in received.values()) and time.monotonic() - end < timeout_s:
        executor.spin_once(timeout_sec=0.05)


def run(params_file: str | None, duration_s: float, bench_overrides: dict, out=sys.stdout,
        until_stamp_s: float | None = None, node_overrides: dict | None = None, monitor=None,
        foxglove_port: int | None = None) -> dict:
    """Start the three nodes, watch /eha_fdd/jam and /diagnostics for ``duration_s`` of wall time
    after the bench's first sample (its latched bench/locked message), stop them. With
    ``until_stamp_s``, run instead until the evaluator reports that stamp (``duration_s`` then
    bounds the wait), so a slow machine still covers the whole scenario (its indicators come every
    ``service.indicator_decimation``-th sample: the stamp is reached within that many samples). ``node_overrides``
    are parameters given to the detector and the evaluator; ``monitor`` (benchmarks) has
    ``attach(node)``, called before the nodes start, and ``poll(procs)``, called as it spins.
    With ``foxglove_port``, a fourth process serves the signals to Foxglove (``foxglove_live``).

    Returns {'jam': bool, 'jam_stamp_s': input stamp of the first rise or None, 'last_stamp_s': the
    newest input stamp the evaluator has decided on, 'jam_changes': [(s, value)], 'lock_changes':
    [(s, value)], 'diagnostics': {name: (level, message, values)}} (shown, never parsed); times in s
    since the monitor started. SIGINT or SIGTERM once the bench is started ends the run early, with
    'interrupted': True (before that, KeyboardInterrupt: nothing ran yet).
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Bool, Header

    from .. import contract
    from ..io.param_file import load
    from .common import LATCHED_QOS, STATUS_QOS, StopFlag, sensor_qos

    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    procs = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("eha_fdd_run_monitor")
    result = {"jam": False, "jam_stamp_s": None, "last_stamp_s": -1.0, "jam_changes": [], "lock_changes": [],
              "diagnostics": {}}
    t0 = time.monotonic()

    def on_jam(msg: Bool) -> None:
        if not result["jam_changes"] or result["jam_changes"][-1][1] != msg.data:
            result["jam_changes"].append((time.monotonic() - t0, msg.data))
            result["jam"] = result["jam"] or msg.data
            print(f"[{time.monotonic() - t0:7.3f} s] /eha_fdd/jam = {msg.data}", file=out, flush=True)

    def on_lock(msg: Bool) -> None:
        result["lock_changes"].append((time.monotonic() - t0, msg.data))
        print(f"[{time.monotonic() - t0:7.3f} s] bench lock {'engaged' if msg.data else 'released'}",
              file=out, flush=True)

    def on_jam_stamp(msg: Header) -> None:
        if result["jam_stamp_s"] is None:
            result["jam_stamp_s"] = msg.stamp.sec + msg.stamp.nanosec * 1e-9

    def on_indicators(msg: Vector3Stamped) -> None:
        result["last_stamp_s"] = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    received = {}   # status name -> monotonic time it last arrived

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            received[s.name] = time.monotonic()
            level = s.level[0] if isinstance(s.level, bytes) else s.level  # uint8 arrives as bytes
            result["diagnostics"][s.name] = (LEVELS.get(level, level), s.message,
                                             {kv.key: kv.value for kv in s.values})

    node.create_subscription(Bool, contract.JAM.name, on_jam, LATCHED_QOS)
    node.create_subscription(Header, contract.JAM_STAMP.name, on_jam_stamp, LATCHED_QOS)
    if until_stamp_s is not None:   # only when the run waits for a stamp
        node.create_subscription(Vector3Stamped, contract.INDICATORS.name, on_indicators, sensor_qos())
        det, _ = load(params_file)
        decimation = int((node_overrides or {}).get("service.indicator_decimation", det.service.indicator_decimation))
        # the last indicator of a scenario may come up to one decimation period before its end
        until_stamp_s -= decimation * det.detection.sample_time_s
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, on_diag, STATUS_QOS)
    node.create_subscription(Bool, contract.LOCKED.name, on_lock, LATCHED_QOS)
    if monitor is not None:
        monitor.attach(node)
    # one executor for the whole run: rclpy.spin_once(node) adds and removes the node every call
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    with StopFlag() as stop:
        try:
            # the receivers first, and the bench only once the graph is connected, so that its
            # first samples are not lost to discovery
            for process in PROCESSES:
                if process.switch is None:
                    command = node_command(process.executable, params_file, node_overrides or {})
                    procs.append(subprocess.Popen(command, env=env))
            if foxglove_port is not None:
                command = node_command("foxglove", None, {}, arguments=("--port", str(foxglove_port)))
                procs.append(subprocess.Popen(command, env=env))
                print(f"Foxglove live view: ws://127.0.0.1:{foxglove_port} (layout: config/foxglove_layout.json)",
                      file=out, flush=True)
            while not (node.count_publishers(contract.DISTURBANCE.name)
                       and node.count_subscribers(contract.DISTURBANCE.name)
                       and node.count_subscribers(contract.POSITION.name)):
                executor.spin_once(timeout_sec=0.05)
                if stop:   # nothing ran yet: the CLI's exit for an interrupt (before the check: a
                    raise KeyboardInterrupt   # terminal's Ctrl-C stops the nodes too)
                _check_alive(procs)
                if time.monotonic() - t0 > STARTUP_TIMEOUT_S:
                    raise RuntimeError(f"detector and evaluator not up within {STARTUP_TIMEOUT_S:g} s")
            time.sleep(0.5)
            procs.append(subprocess.Popen(node_command("bench", params_file, bench_overrides), env=env))
            while True:
                executor.spin_once(timeout_sec=0.05)
                now = time.monotonic() - t0
                started = result["lock_changes"][0][0] if result["lock_changes"] else None
                if stop:
                    result["interrupted"] = True
                    break
                if started is None and now > STARTUP_TIMEOUT_S:
                    raise RuntimeError(f"the bench published nothing within {STARTUP_TIMEOUT_S:g} s")
                if started is not None and now - started >= duration_s:
                    if until_stamp_s is None:
                        break
                    raise RuntimeError(f"the evaluator did not reach stamp {until_stamp_s:g} s in {duration_s:g} s")
                if until_stamp_s is not None and result["last_stamp_s"] >= until_stamp_s:
                    _final_statuses(executor, received)
                    break
                _check_alive(procs)
                if monitor is not None:
                    monitor.poll(procs)
        finally:
            stop_processes(procs, signal.SIGINT, 5.0)
            executor.shutdown()
            node.destroy_node()
            rclpy.shutdown()
    return result
