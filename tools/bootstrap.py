#!/usr/bin/env python3
"""Single entry point on a fresh machine (needs only python3 >= 3.10, stdlib only).

    python3 tools/bootstrap.py demo [args...]        -> <venv>/bin/eha-fdd demo [args...]
    python3 tools/bootstrap.py test [pytest args...] -> <venv>/bin/python -m pytest test [args, default -q]

Creates/reuses <repo>/.venv and installs the requirements plus the repo (editable) into it,
skipping pip when the stamp in the venv matches the current dependency files; then builds the
message package interfaces/eha_fdd_interfaces into the venv (cmake, a C and a C++ compiler), skipped
while its sources and the dependency files are unchanged.
"""
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VENV = REPO / ".venv"
BIN = VENV / "bin"
STAMP = VENV / ".bootstrap-stamp"
# Everything that can change what pip would install.
HASHED = ["requirements.txt", "requirements-dev.txt", "setup.py", "setup.cfg", "package.xml"]
PROFILES = {"demo": "requirements.txt", "test": "requirements-dev.txt"}
INTERFACES = REPO / "interfaces" / "eha_fdd_interfaces"
INTERFACES_STAMP = VENV / ".interfaces-stamp"


class BootstrapError(Exception):
    pass


def log(msg):
    print(f"bootstrap: {msg}", file=sys.stderr, flush=True)


def deps_digest():
    h = hashlib.sha256()
    for name in HASHED:
        p = REPO / name
        h.update(name.encode() + b"\0")
        h.update(p.read_bytes() if p.exists() else b"<missing>")
        h.update(b"\0")
    return h.hexdigest()


def ensure_venv():
    # "Complete" = interpreter and pip both present; a half-created venv is rebuilt from scratch.
    if (BIN / "python").exists() and (BIN / "pip").exists():
        return
    try:
        import venv
    except ImportError:
        raise BootstrapError("python venv module missing (Debian/Ubuntu: apt install python3-venv)")
    log("creating venv" if not VENV.exists() else "recreating incomplete venv")
    try:
        # A python without ensurepip (Debian without python3-venv) fails here with CalledProcessError.
        venv.EnvBuilder(with_pip=True, clear=True).create(str(VENV))
    except (subprocess.CalledProcessError, OSError) as e:
        shutil.rmtree(VENV, ignore_errors=True)
        raise BootstrapError(f"could not create venv at {VENV} ({e.__class__.__name__}); "
                             "on Debian/Ubuntu: apt install python3-venv")


def ensure_installed(profile):
    digest = deps_digest()
    # The test profile (requirements-dev.txt) is a superset of demo, so it satisfies both.
    ok = {"demo": ("demo", "test"), "test": ("test",)}[profile]
    try:
        stamp_digest, stamp_profile = STAMP.read_text().split()
    except (OSError, ValueError):
        stamp_digest = stamp_profile = None
    if stamp_digest == digest and stamp_profile in ok:
        return
    if stamp_digest is None:
        log("installing requirements (first run, ~1 min)")
    else:
        log("dependency files changed, reinstalling" if stamp_digest != digest
            else f"installing {PROFILES[profile]}")
    # --use-pep517: legacy `setup.py develop` would honour setup.cfg's [develop] script_dir and
    # put the console scripts in .venv/lib/eha_fdd instead of .venv/bin.
    cmd = [str(BIN / "python"), "-m", "pip", "install", "--disable-pip-version-check", "-q",
           "-r", str(REPO / PROFILES[profile]), "--use-pep517", "-e", str(REPO)]
    rc = subprocess.call(cmd, cwd=REPO)
    if rc != 0:
        raise BootstrapError(f"pip install failed (exit {rc}); see pip output above")
    STAMP.write_text(f"{digest} {profile}\n")


def interfaces_digest():
    h = hashlib.sha256(deps_digest().encode())   # new generator wheels: build again
    for p in sorted(q for q in INTERFACES.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(INTERFACES)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def ensure_interfaces():
    """Build interfaces/eha_fdd_interfaces (rosidl: JamStatus) with the venv's ament_cmake and rosidl
    wheels and install it into the venv as colcon would into an install prefix: the Python module into
    site-packages, the type-support libraries into lib/, which the ROS wheels put on the library path.
    """
    digest = interfaces_digest()
    if INTERFACES_STAMP.is_file() and INTERFACES_STAMP.read_text().strip() == digest:
        return
    missing = [tool for tool in ("cc", "c++") if shutil.which(tool) is None]
    if missing:   # everything but eha_fdd/jam_status works without it (ros/common.interfaces_installed)
        log(f"not building {INTERFACES.relative_to(REPO)}: no {' or '.join(missing)} (Debian/Ubuntu: apt install g++); "
            "eha_fdd/jam_status is not published, its fields stay in /diagnostics")
        return
    # cmake and a build tool from PyPI where the machine has none
    tools = {"cmake": "cmake", "ninja": "ninja"} if shutil.which("make") is None else {"cmake": "cmake"}
    wheels = [wheel for tool, wheel in tools.items() if shutil.which(tool) is None and not (BIN / tool).exists()]
    if wheels:
        log(f"installing {' and '.join(wheels)} from PyPI into the venv to build the message package")
        if subprocess.call([str(BIN / "python"), "-m", "pip", "install", "-q", *wheels]) != 0:
            raise BootstrapError(f"pip install {' '.join(wheels)} failed (see the output above)")
    cmake = shutil.which("cmake") or str(BIN / "cmake")
    generator = ["-G", "Ninja"] if "ninja" in tools else []
    build = VENV / "build" / INTERFACES.name
    shutil.rmtree(build, ignore_errors=True)   # configured afresh: an old cache may name another venv
    build.mkdir(parents=True)
    build_log = build / "build.log"
    env = dict(child_env(), CMAKE_PREFIX_PATH=str(VENV), AMENT_PREFIX_PATH=str(VENV))
    log(f"building the message package {INTERFACES.relative_to(REPO)} into the venv (~15 s)")
    steps = [[cmake, "-S", str(INTERFACES), "-B", str(build), *generator, f"-DCMAKE_INSTALL_PREFIX={VENV}",
              f"-DPython3_EXECUTABLE={BIN / 'python'}", "-DBUILD_TESTING=OFF"],
             [cmake, "--build", str(build), "--target", "install", "--parallel", str(os.cpu_count() or 1)]]
    with open(build_log, "w") as out:
        for cmd in steps:
            if subprocess.call(cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT) != 0:
                tail = build_log.read_text().splitlines()[-15:]
                raise BootstrapError("building {} failed ({}); its output: {}\n{}".format(
                    INTERFACES.relative_to(REPO), " ".join(cmd[:2]), build_log, "\n".join(tail)))
    INTERFACES_STAMP.write_text(digest + "\n")


def child_env():
    env = dict(os.environ)
    # Keep the demo/tests off the LAN unless the caller explicitly chose a discovery range.
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Same effect as `activate`, so subprocesses (colcon, scripts) resolve to the venv.
    env["VIRTUAL_ENV"] = str(VENV)
    env["PATH"] = str(BIN) + os.pathsep + env.get("PATH", "")
    env.pop("PYTHONHOME", None)
    return env


def names_target(args):
    # True if the user already passed a test file/node id (test/x.py, test/x.py::t), so adding the
    # whole `test` dir would run everything. Bare words are not paths: they may be `-k` values.
    return any(("/" in a or "::" in a or a.endswith(".py")) and (REPO / a.split("::")[0]).exists()
               for a in args if not a.startswith("-"))


def main(argv):
    if len(argv) < 1 or argv[0] not in PROFILES:
        print("usage: bootstrap.py {demo|test} [args...]", file=sys.stderr)
        return 2
    if sys.version_info < (3, 10):
        raise BootstrapError(f"python >= 3.10 required, this is {sys.version.split()[0]}")
    profile, extra = argv[0], argv[1:]
    ensure_venv()
    ensure_installed(profile)
    ensure_interfaces()
    if profile == "demo":
        cmd = [str(BIN / "eha-fdd"), "demo", *extra]
    else:
        args = extra or ["-q"]
        cmd = [str(BIN / "python"), "-m", "pytest", *([] if names_target(args) else ["test"]), *args]
    try:
        rc = subprocess.call(cmd, cwd=REPO, env=child_env())
    except OSError as e:
        raise BootstrapError(f"cannot run {cmd[0]}: {e.strerror}")
    # pytest exit 5 = "no tests collected": not a failure for a scaffold with no tests yet / -k filters.
    return 0 if profile == "test" and rc == 5 else rc


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except BootstrapError as e:
        print(f"bootstrap: error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        sys.exit(130)
