"""Shared test helpers: a linear EHA plant in closed loop, simulated independently of the core.

The plant is ``eha_model`` (Eq. 3.56-3.60 in SI, the model the observers are built on),
discretised exactly (zero-order hold, scipy's ``cont2discrete``) at a substep of the 1 ms
controller/observer step, so that a load that varies within one sample (a sinusoid) is
integrated accurately while the motor torque stays held over the whole sample, as the
observer's own exact-ZOH discretisation assumes.

The controller is the bench's structure reduced to essentials: proportional position loop
giving a motor-speed reference, PI speed loop giving the torque, both acting on the
*measured* (possibly noisy) signals. ``jam_at_s`` locks the piston (the thesis's mechanical
jam) from that instant on.

Use it through the ``sim`` fixture (the module itself), e.g. ``sim.simulate(...)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import os

import numpy as np
import pytest
from scipy.signal import cont2discrete

from eha_fdd.core.model import eha_model
from eha_fdd.core.params import EhaParams

# state scaling for the discretisation: [m, m/s, Pa, rad/s] span 1e-3 .. 1e7
_SCALE = np.array([1e-3, 1e-2, 1e7, 1e2])

# Position loop: speed reference per metre of position error. Speed loop: PI on motor speed.
# Chosen so the continuous closed loop is well damped (checked in test_model.py).
KP_POSITION = 2.0e4         # (rad/s) per m: ~9 rad/s position bandwidth (D_p/A_p = 4.5e-4 m/rad)
KP_SPEED = 0.3              # N*m per rad/s
KI_SPEED = 6.0              # N*m per rad


@lru_cache(maxsize=8)
def _plant_discrete(substep_s: float, locked: bool = False):
    model = eha_model(EhaParams())
    a, b = model.A.copy(), model.B.copy()
    if locked:  # piston mechanically locked: x' = v = 0, the lock takes any force
        a[:2, :], a[:, 1], b[:2, :] = 0.0, 0.0, 0.0
    s, si = np.diag(_SCALE), np.diag(1.0 / _SCALE)
    a_s, b_s = si @ a @ s, si @ b
    phi, gam, *_ = cont2discrete((a_s, b_s, np.eye(4), np.zeros((4, 2))), substep_s, method="zoh")
    return s @ phi @ si, s @ gam


def closed_loop_matrix() -> np.ndarray:
    """Continuous closed loop (states x, v, p_L, w, speed-error integral) of the test controller."""
    model = eha_model(EhaParams())
    A, B = model.A, model.B
    bu = B[:, 0]
    acl = np.zeros((5, 5))
    acl[:4, :4] = A
    # torque = KP_SPEED * (KP_POSITION * (r - x) - w) + KI_SPEED * q,  q' = KP_POSITION * (r - x) - w
    acl[:4, 0] += -bu * KP_SPEED * KP_POSITION
    acl[:4, 3] += -bu * KP_SPEED
    acl[:4, 4] += bu * KI_SPEED
    acl[4, 0], acl[4, 3] = -KP_POSITION, -1.0
    return acl


@dataclass
class Run:
    t: np.ndarray                 # sample instants, s
    torque_n_m: np.ndarray        # command applied (held) over [t_k, t_k + T)
    position_m: np.ndarray        # measured at t_k
    speed_rad_per_s: np.ndarray   # measured at t_k
    reference_m: np.ndarray
    disturbance_n: np.ndarray     # true load at t_k
    true_position_m: np.ndarray
    true_speed_rad_per_s: np.ndarray
    true_pressure_pa: np.ndarray


def simulate(disturbance, duration_s: float, sample_time_s: float = 1e-3, substeps: int = 10,
             reference=None, position_noise=None, speed_noise=None, seed: int = 0,
             open_loop_torque=None, jam_at_s: float | None = None) -> Run:
    """Simulate the plant for ``duration_s``.

    ``disturbance(t)`` and ``reference(t)`` take an array of times. ``position_noise`` is
    ``(quantum_m, sigma_m)``: gaussian added, then rounded to the quantum; ``speed_noise`` a
    gaussian sigma in rad/s. ``open_loop_torque(t)``, if given, replaces the controller.
    ``jam_at_s``: from that sample on the piston is locked where it is (the thesis's jam: a
    mechanical lock); pressure and motor keep their dynamics, the load no longer acts.
    """
    n = int(round(duration_s / sample_time_s))
    h = sample_time_s / substeps
    phi, gam = _plant_discrete(h)
    gu, gd = gam[:, 0], gam[:, 1]
    t = np.arange(n) * sample_time_s
    # load at the midpoint of every substep (midpoint rule within the ZOH substep)
    t_sub = (np.arange(n * substeps) + 0.5) * h
    d_sub = np.asarray(disturbance(t_sub), dtype=float).reshape(n, substeps)
    d_samples = np.asarray(disturbance(t), dtype=float)
    ref = np.zeros(n) if reference is None else np.asarray(reference(t), dtype=float)
    rng = np.random.default_rng(seed)
    x = np.zeros(4)
    q = 0.0
    out = np.zeros((n, 4))
    torque = np.zeros(n)
    pos_meas = np.zeros(n)
    spd_meas = np.zeros(n)
    jam_k = n if jam_at_s is None else int(round(jam_at_s / sample_time_s))
    for k in range(n):
        if k == jam_k:
            phi, gam = _plant_discrete(h, True)
            gu, gd = gam[:, 0], gam[:, 1]
            x = x.copy()
            x[1] = 0.0
        out[k] = x
        y = x[0]
        if position_noise is not None:
            quantum, sigma = position_noise
            y = np.round((y + sigma * rng.standard_normal()) / quantum) * quantum
        w = x[3]
        if speed_noise is not None:
            w = w + speed_noise * rng.standard_normal()
        pos_meas[k], spd_meas[k] = y, w
        if open_loop_torque is None:
            e_w = KP_POSITION * (ref[k] - y) - w
            u = KP_SPEED * e_w + KI_SPEED * q
            q += e_w * sample_time_s
        else:
            u = float(open_loop_torque(t[k]))
        torque[k] = u
        for j in range(substeps):
            x = phi @ x + gu * u + gd * d_sub[k, j]
    return Run(t, torque, pos_meas, spd_meas, ref, d_samples, out[:, 0], out[:, 3], out[:, 2])


def estimate(design, run: Run, detection=None) -> np.ndarray:
    """Disturbance estimates of pipeline.Estimator fed with the run's torque, position, speed."""
    from eha_fdd.core.params import DetectionParams
    from eha_fdd.core.pipeline import Estimator

    est = Estimator(design, detection or DetectionParams(), EhaParams())
    return np.array([est.step(u, y, w, r).disturbance_n for u, y, w, r in
                     zip(run.torque_n_m.tolist(), run.position_m.tolist(),
                         run.speed_rad_per_s.tolist(), run.reference_m.tolist())])


def settling_time(t: np.ndarray, value: np.ndarray, target: float, t_start: float, band: float) -> float:
    """Time after ``t_start`` from which |value - target| <= band * |target| for good (inf if never)."""
    outside = np.flatnonzero((t >= t_start) & (np.abs(value - target) > band * abs(target)))
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(t) - 1:
        return float("inf")
    return float(t[last + 1] - t_start)


@pytest.fixture(scope="session")
def sim():
    """The helper module's functions, for tests that prefer a fixture."""
    import sys
    return sys.modules[__name__]


def dds_domain(n: int) -> int:
    """ROS_DOMAIN_ID ``n`` shifted by $EHA_FDD_TEST_DOMAIN_OFFSET, so that two checkouts can run
    their live tests at the same time on one machine without hearing each other.
    """
    return n + int(os.environ.get("EHA_FDD_TEST_DOMAIN_OFFSET", "0"))


def ros_client(monkeypatch, domain: int, name: str = "test_client"):
    """Generator behind the live-node fixtures: an rclpy client node on DDS domain ``domain``
    (loopback only) and ``start(node, overrides, namespace, params_file)`` for node processes (it returns
    the process), all ended after.
    """
    import subprocess

    import rclpy

    from eha_fdd.ros.run import node_command

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    rclpy.init()
    node = rclpy.create_node(name)
    procs = []

    def start(name, overrides=None, namespace=None, params_file=None):
        procs.append(subprocess.Popen(node_command(name, params_file, overrides or {}, namespace),
                                      env=dict(os.environ)))
        return procs[-1]

    yield node, start
    for p in procs:
        if p.poll() is None:
            p.terminate()
        p.wait(timeout=10)
    node.destroy_node()
    rclpy.shutdown()


def spin_until(node, predicate, timeout: float) -> bool:
    """Spin ``node`` until ``predicate()`` holds (True) or ``timeout`` seconds pass (False)."""
    import time

    import rclpy

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.02)
        if predicate():
            return True
    return False


def call_service(node, client, request, timeout: float = 15.0, attempts: int = 1):
    """The response of ``client`` (on ``node``) to ``request``, spinning ``node`` until it comes.

    ``attempts`` > 1 sends the request again when no response came within ``timeout / attempts``: for
    idempotent requests only. A first call just after discovery can lose its response (the server's
    response writer not yet matched with the client: ros2/rmw_fastrtps#238 closed the request side), and
    CI saw exactly that once: a GetState with no response in 15 s, passing on every rerun.
    """
    assert client.wait_for_service(timeout_sec=timeout), client.srv_name
    for _ in range(attempts):
        future = client.call_async(request)
        if spin_until(node, future.done, timeout / attempts):
            return future.result()
        client.remove_pending_request(future)
    raise AssertionError(f"{client.srv_name}: no response in {timeout} s ({attempts} attempts)")


class DisturbanceFeed:
    """The evaluator's inputs from a client node: the detector's one message per sample on
    eha_fdd/disturbance (rate in force.y, abs(e) in force.z), stamps 1 ms apart from 1 ms on.
    """

    def __init__(self, node):
        from geometry_msgs.msg import WrenchStamped

        from eha_fdd import contract
        from eha_fdd.ros.common import SENSOR_QOS

        self.node, self.msg_type, self.stamp = node, WrenchStamped, 0
        self.frame_id = contract.FRAME_ID   # the layout it sends (contract.DISTURBANCE_LAYOUTS)
        self.pub = node.create_publisher(WrenchStamped, contract.DISTURBANCE.name, SENSOR_QOS)

    def __call__(self, n: int, rate_amplitude: float, error_m: float) -> None:
        """``n`` samples of a rate alternating +-``rate_amplitude`` (variance ~ amplitude^2) and ``error_m``."""
        import rclpy

        for k in range(n):
            self.stamp += 1_000_000
            m = self.msg_type()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(self.stamp, 1_000_000_000)
            m.header.frame_id = self.frame_id
            m.wrench.force.y = rate_amplitude * (1 if k % 2 else -1)
            m.wrench.force.z = error_m
            self.pub.publish(m)
            if k % 50 == 0:
                rclpy.spin_once(self.node, timeout_sec=0.0)
