#!/usr/bin/env python3
"""Create or refresh the project's virtual environment.

Steps: create ``.venv``; install the pinned requirements (ROS 2 Kilted wheels among them);
repair the wheels' exported CMake include paths; build and install the ``msg_defs/``
interface package (``mcem_msgs``) into the venv with cmake; ``pip install -e .``.

A stamp file, written only after every step succeeded and the result was checked, records a
hash of every input. When the stamp matches nothing is done, and a failed run never leaves a
stamp behind, so a half-built venv is never mistaken for a good one.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MIN_CMAKE = (3, 20)
#: files whose content decides whether the venv is current
INPUTS = ["requirements.txt", "setup.py", "setup.cfg", "package.xml", "tools/bootstrap.py"]
STAMP_NAME = ".mcem_ros-stamp"


class BootstrapError(RuntimeError):
    """A set-up step failed; the message says what failed and what to do."""


def log(msg: str) -> None:
    """One progress line on stdout."""
    print(f"[bootstrap] {msg}", flush=True)


def inputs_hash() -> str:
    """Hash of every file the environment is built from."""
    h = hashlib.sha256()
    files = [ROOT / p for p in INPUTS]
    files += sorted(p for p in (ROOT / "msg_defs").rglob("*") if p.is_file())
    for f in files:
        h.update(str(f.relative_to(ROOT)).encode())
        h.update(f.read_bytes() if f.exists() else b"<missing>")
    h.update(sys.version.encode())
    return h.hexdigest()


def run(cmd: list[str], what: str, hint: str, env: dict[str, str] | None = None,
        cwd: Path | None = None, log_file: Path | None = None) -> None:
    """Run ``cmd``; on failure raise BootstrapError naming the step and a remedy."""
    log(f"{what}: {' '.join(cmd)}")
    out = None
    if log_file is not None:
        log_file.parent.mkdir(parents=True, exist_ok=True)
        out = log_file.open("w")
    try:
        proc = subprocess.run(cmd, env=env, cwd=cwd, stdout=out, stderr=subprocess.STDOUT if out else None)
    except FileNotFoundError as exc:
        raise BootstrapError(f"{what} failed: {exc.filename} not found. {hint}") from exc
    finally:
        if out is not None:
            out.close()
    if proc.returncode != 0:
        tail = ""
        if log_file is not None and log_file.exists():
            lines = log_file.read_text(errors="replace").splitlines()[-25:]
            tail = "\n    " + "\n    ".join(lines) + f"\n  (full log: {log_file})"
        raise BootstrapError(f"{what} failed with exit code {proc.returncode}.{tail}\n  {hint}")


def check_cmake() -> str:
    """Return the cmake executable, or raise if it is missing or older than MIN_CMAKE."""
    cmake = shutil.which("cmake")
    need = ".".join(map(str, MIN_CMAKE))
    hint = f"Install cmake >= {need} (Debian: `apt-get install cmake`) and run make again."
    if cmake is None:
        raise BootstrapError(f"cmake not found on PATH; building msg_defs/ needs cmake >= {need}. {hint}")
    text = subprocess.run([cmake, "--version"], capture_output=True, text=True).stdout
    m = re.search(r"version (\d+)\.(\d+)", text)
    if not m:
        raise BootstrapError(f"could not read the cmake version from {text!r}. {hint}")
    version = (int(m.group(1)), int(m.group(2)))
    if version < MIN_CMAKE:
        raise BootstrapError(f"cmake {version[0]}.{version[1]} is too old; need >= {need}. {hint}")
    return cmake


def venv_python(venv: Path) -> Path:
    """The interpreter of the venv."""
    return venv / "bin" / "python"


def fix_exported_include_dirs(venv: Path) -> int:
    """Point the wheels' exported Python/numpy include dirs at this interpreter's.

    The ROS wheels were built under /opt/python/cp3XX-cp3XX and export those paths in
    ``share/*/cmake/export_*__rosidl_generator_pyExport.cmake``; CMake then refuses the
    imported targets because the directories do not exist here.
    """
    py = venv_python(venv)
    probe = subprocess.run(
        [str(py), "-c",
         "import sysconfig, numpy; print(sysconfig.get_paths()['include']); print(numpy.get_include())"],
        capture_output=True, text=True, check=True).stdout.split("\n")
    py_inc, np_inc = probe[0].strip(), probe[1].strip()
    changed = 0
    for f in (venv / "share").glob("*/cmake/export_*__rosidl_generator_pyExport.cmake"):
        text = f.read_text()
        new = re.sub(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+", py_inc, text)
        new = re.sub(r"[^;\"]*/numpy/_core/include", np_inc, new)
        if new != text:
            f.write_text(new)
            changed += 1
    return changed


def build_msgs(venv: Path, cmake: str) -> None:
    """Configure, build and install msg_defs/ into the venv prefix."""
    build = ROOT / "build" / "msg_defs"
    if build.exists():
        shutil.rmtree(build)
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = str(venv)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env.pop("PYTHONPATH", None)
    hint = ("The interface build of msg_defs/ failed: check the .msg/.srv files named in the log; "
            "the venv was left unmarked, so the next `make` retries from scratch.")
    py = str(venv_python(venv))
    run([cmake, "-S", str(ROOT / "msg_defs"), "-B", str(build), f"-DCMAKE_INSTALL_PREFIX={venv}",
         f"-DPython3_EXECUTABLE={py}", "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release"],
        "configure msg_defs", hint, env=env, log_file=build.parent / "msg_defs-configure.log")
    run([cmake, "--build", str(build), "-j", str(os.cpu_count() or 2)],
        "build msg_defs", hint, env=env, log_file=build.parent / "msg_defs-build.log")
    run([cmake, "--install", str(build)], "install msg_defs", hint, env=env,
        log_file=build.parent / "msg_defs-install.log")


def install_console_script(venv: Path) -> Path:
    """``<venv>/bin/mcem`` besides the ``lib/mcem_ros/`` executables that `ros2 run` finds."""
    script = venv / "bin" / "mcem"
    script.write_text(f"#!{venv_python(venv)}\n"
                      "# the mcem command of mcem_ros (written by tools/bootstrap.py)\n"
                      "import sys\n\nfrom mcem_ros.cli import main\n\nsys.exit(main())\n")
    script.chmod(0o755)
    return script


def verify(venv: Path) -> None:
    """Import rclpy and the generated interfaces, and make a MuJoCo env, with the venv's interpreter."""
    code = ("import rclpy, numpy, filterpy, rosbags, mcap, cma, matplotlib, gymnasium;"
            "gymnasium.make('InvertedPendulum-v5').close();"
            "from mcem_msgs.msg import StateVector, CommandVector, Reward, Step, EpisodeEvent, PolicyParams,"
            " IterationStats;"
            "from mcem_msgs.srv import ResetEpisode;"
            "from nav_msgs.msg import Odometry; from trajectory_msgs.msg import JointTrajectory;"
            "import mcem_ros")
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    run([str(venv_python(venv)), "-c", code], "verify the environment",
        "The environment is incomplete; see the error above. Run `make clean-venv` and `make` again.",
        env=env, cwd=Path("/"))


def bootstrap(venv: Path, force: bool = False) -> None:
    """Build the venv (requirements, message packages, mcem_ros) unless its stamp is current."""
    stamp = venv / STAMP_NAME
    digest = inputs_hash()
    if not force and stamp.exists() and stamp.read_text().strip() == digest and venv_python(venv).exists():
        log(f"{venv.name} is up to date")
        return
    cmake = check_cmake()  # fail early, before any download
    if stamp.exists():
        stamp.unlink()
    if not venv_python(venv).exists():
        run([sys.executable, "-m", "venv", str(venv)], "create the venv",
            "Install Python's venv module (Debian: `apt-get install python3-venv`).")
    pip = [str(venv_python(venv)), "-m", "pip", "--disable-pip-version-check"]
    run(pip + ["install", "-q", "-r", str(ROOT / "requirements.txt")], "install pinned requirements",
        "A package could not be installed; check the registry is reachable and the pins in requirements.txt.")
    n = fix_exported_include_dirs(venv)
    log(f"repaired exported include dirs in {n} CMake file(s)")
    build_msgs(venv, cmake)
    run(pip + ["install", "-q", "--no-deps", "--no-build-isolation", "-e", str(ROOT)],
        "install mcem_ros (editable)", "Check setup.py/setup.cfg.")
    log(f"console script: {install_console_script(venv)}")
    verify(venv)
    stamp.write_text(digest + "\n")
    log(f"{venv.name} is ready")


def main(argv: list[str] | None = None) -> int:
    """Command line of the bootstrap; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--venv", type=Path, default=ROOT / ".venv", help="venv folder (default: .venv)")
    parser.add_argument("--force", action="store_true", help="rebuild even when the stamp matches")
    args = parser.parse_args(argv)
    try:
        bootstrap(args.venv.resolve(), force=args.force)
    except BootstrapError as exc:
        print(f"[bootstrap] ERROR: {exc}", file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
