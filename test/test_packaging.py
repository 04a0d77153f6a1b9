"""Packaging tests: prove the ament_python layout without importing ROS."""
import configparser
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from eha_fdd.ros.run import PROCESSES

REPO = Path(__file__).resolve().parents[1]
PKG = "eha_fdd"
# the command and every process eha-fdd run and the launch file start
SCRIPTS = ["eha-fdd", *(p.executable for p in PROCESSES)]
# What a ROS workspace's src/eha_fdd would contain (no venv / build artefacts / git).
PACKAGE_ENTRIES = ["package.xml", "setup.py", "setup.cfg", "resource", PKG, "config", "bags", "launch", "interfaces"]
INTERFACES = "eha_fdd_interfaces"
# colcon stops at a package's directory: the message package inside this one is a base path of its own
BASE_PATHS = [f"src/{PKG}", f"src/{PKG}/interfaces"]
COPY_IGNORE = shutil.ignore_patterns(".venv", "build", "install", "log", ".git",
                                     "__pycache__", "*.egg-info", ".pytest_cache")


def test_ament_resource_marker_and_script_dirs():
    assert (REPO / "resource" / PKG).is_file()
    # configparser without interpolation: '$base' must be kept literally.
    cfg = configparser.RawConfigParser()
    cfg.read(REPO / "setup.cfg")
    # ros2 run looks for executables in lib/<pkg>, not bin/.
    assert cfg.get("develop", "script_dir") == f"$base/lib/{PKG}"
    assert cfg.get("install", "install_scripts") == f"$base/lib/{PKG}"


def _tail(text, n=4000):
    return text[-n:] if text else ""


def test_colcon_build_installs_ament_layout(tmp_path):
    # colcon must come from this interpreter's venv: it builds with sys.executable's setuptools.
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.skip(f"colcon not installed next to {sys.executable} (pip install -r requirements-dev.txt)")

    src = tmp_path / "src" / PKG
    src.mkdir(parents=True)
    for name in PACKAGE_ENTRIES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=COPY_IGNORE)
        elif p.exists():
            shutil.copy2(p, src / name)

    # Isolate from user colcon config and from any sourced ROS/colcon workspace; the venv is the underlay
    # (what sourcing /opt/ros/jazzy/setup.bash is on a ROS install) for the message package's CMake build.
    env = {k: v for k, v in os.environ.items()
           if k not in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "COLCON_DEFAULTS_FILE")}
    env["COLCON_HOME"] = str(tmp_path / "colcon_home")
    env["CMAKE_PREFIX_PATH"] = env["AMENT_PREFIX_PATH"] = sys.prefix
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    proc = subprocess.run([str(colcon), "build", "--base-paths", *BASE_PATHS,
                           "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"],
                          cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    pkg_log = tmp_path / "log" / "latest_build" / PKG / "stderr.log"
    details = (f"colcon exit {proc.returncode}\n--- stderr ---\n{_tail(proc.stderr)}"
               f"\n--- stdout ---\n{_tail(proc.stdout)}"
               + (f"\n--- {PKG} stderr.log ---\n{_tail(pkg_log.read_text())}" if pkg_log.exists() else ""))
    assert proc.returncode == 0, details

    install = tmp_path / "install"
    prefix = install / PKG
    for script in SCRIPTS:
        exe = prefix / "lib" / PKG / script
        assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing or not executable\n{details}"
    for rel in [f"share/{PKG}/package.xml", f"share/{PKG}/config/{PKG}.yaml", f"share/{PKG}/launch/{PKG}.launch.py",
                f"share/{PKG}/config/diagnostic_analyzers.yaml",
                f"share/ament_index/resource_index/packages/{PKG}"]:
        assert (prefix / rel).is_file(), f"{prefix / rel} missing\n{details}"
    assert (install / "setup.sh").is_file(), details
    # the message package, importable from the workspace (not the venv's copy) once it is sourced
    where = subprocess.run(["bash", "-c", f'. install/setup.sh && "{sys.executable}" -c "from {INTERFACES}.msg '
                            f'import JamStatus; import {INTERFACES}; print({INTERFACES}.__file__)"'],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert where.stdout.strip().startswith(str(install / INTERFACES)), f"{where.stdout!r}\n{where.stderr}"

    # Running the installed entry point proves the installed package is importable.
    cli = prefix / "lib" / PKG / "eha-fdd"
    run = subprocess.run(["bash", "-c", f'. install/setup.sh && "{cli}" --help'], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"eha-fdd --help exit {run.returncode}\n{run.stderr}\n{run.stdout}"
    # The venv also has an editable install of the repo: check the sourced workspace wins, so the
    # --help above really exercised the colcon-installed copy.
    where = subprocess.run(["bash", "-c", f'. install/setup.sh && "{sys.executable}" -c '
                            '"import eha_fdd; print(eha_fdd.__file__)"'],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert where.stdout.strip().startswith(str(prefix)), f"eha_fdd imported from {where.stdout!r}\n{where.stderr}"
    # `ros2 run eha_fdd detector` executes lib/eha_fdd/detector: run it as ros2 would, with the
    # installed parameter file plus a bad override, and expect the node's one-line refusal.
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    detection:\n      rate_cutoff_hz: -1.0\n")
    node = prefix / "lib" / PKG / "detector"
    share_cfg = prefix / "share" / PKG / "config" / "eha_fdd.yaml"
    env_ros = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run = subprocess.run(["bash", "-c", f'. install/setup.sh && "{node}" --ros-args --params-file "{share_cfg}" '
                          f'--params-file "{bad}"'], cwd=tmp_path, env=env_ros, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2 and "detection.rate_cutoff_hz" in run.stderr, run.stderr
    assert "Traceback" not in run.stderr


def test_bootstrap_without_a_compiler_skips_the_message_package(monkeypatch, tmp_path, capsys):
    """On a machine with python3 alone, the README's commands still set everything else up: the message
    package is skipped in one line (no stamp written: a later run with a compiler builds it).
    """
    import importlib.util

    spec = importlib.util.spec_from_file_location("bootstrap_under_test", REPO / "tools" / "bootstrap.py")
    bootstrap = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bootstrap)
    monkeypatch.setattr(bootstrap, "INTERFACES_STAMP", tmp_path / "stamp")
    monkeypatch.setattr(bootstrap.shutil, "which", lambda tool: None if tool in ("cc", "c++") else f"/usr/bin/{tool}")
    monkeypatch.setattr(bootstrap.subprocess, "call", lambda *a, **k: pytest.fail(f"ran {a[0]}"))
    bootstrap.ensure_interfaces()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not building interfaces/eha_fdd_interfaces: no cc or c++" in err[0], err
    assert not (tmp_path / "stamp").exists()
