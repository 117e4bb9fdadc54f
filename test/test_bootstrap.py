"""The set-up stops with a clear message on a bad toolchain and never marks a broken venv good."""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

from conftest import REPO

BOOTSTRAP = REPO / "tools" / "bootstrap.py"


def _fake_cmake(folder: Path, version: str, fail_build: bool = False) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / "cmake"
    script.write_text("#!/bin/sh\n"
                      f'if [ "$1" = "--version" ]; then echo "cmake version {version}"; exit 0; fi\n'
                      + ('echo "CMake Error: rosidl_generate_interfaces failed" >&2; exit 1\n'
                         if fail_build else "exit 0\n"))
    script.chmod(0o755)
    return dict(os.environ, PATH=f"{folder}{os.pathsep}{os.environ['PATH']}")


def _base_python() -> str:
    return getattr(sys, "_base_executable", sys.executable)


def test_old_cmake_stops_before_anything_is_built(tmp_path):
    venv = tmp_path / "venv"
    proc = subprocess.run([_base_python(), str(BOOTSTRAP), "--venv", str(venv)], text=True,
                          capture_output=True, env=_fake_cmake(tmp_path / "bin", "3.10.2"))
    assert proc.returncode != 0
    assert "cmake 3.10 is too old; need >= 3.20" in proc.stderr + proc.stdout
    assert "apt-get install cmake" in proc.stderr + proc.stdout
    assert not venv.exists()


def test_failed_interface_build_leaves_the_venv_unmarked(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([_base_python(), "-m", "venv", str(venv)], check=True)
    # make this venv see the installed requirements, so that only the interface build runs
    site = next((venv / "lib").glob("python3*/site-packages"))
    (site / "reuse.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    proc = subprocess.run([_base_python(), str(BOOTSTRAP), "--venv", str(venv)], text=True,
                          capture_output=True, env=_fake_cmake(tmp_path / "bin", "3.25.1", fail_build=True))
    out = proc.stderr + proc.stdout
    assert proc.returncode != 0, out
    assert "configure msg_defs failed" in out and "rosidl_generate_interfaces failed" in out
    assert "the next `make` retries" in out
    assert not (venv / ".mcem_ros-stamp").exists()


def test_the_venv_has_the_mcem_command():
    import subprocess
    import sys
    from pathlib import Path

    mcem = Path(sys.prefix) / "bin" / "mcem"
    assert mcem.is_file(), "tools/bootstrap.py installs <venv>/bin/mcem"
    out = subprocess.run([str(mcem), "run", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--resume" in out.stdout, out.stderr
