"""colcon build of this repository and msg_defs/ into a temporary workspace, resolved like `ros2 run`."""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

VENV_PREFIX = Path(sys.prefix)
COLCON = VENV_PREFIX / "bin" / "colcon"


def _declared_nodes() -> dict:
    """The NODES mapping of setup.py (executable -> entry point), read without running setup()."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "NODES" for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py declares no NODES")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """(install base, environment of a shell that sourced it) after a colcon build."""
    if not COLCON.exists():
        pytest.fail(f"{COLCON} is missing: run `make venv`")
    ws = tmp_path_factory.mktemp("colcon_ws")
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV_PREFIX), CMAKE_PREFIX_PATH=str(VENV_PREFIX))
    cmd = [str(COLCON), "--log-base", str(ws / "log"), "build",
           "--base-paths", str(REPO), str(REPO / "msg_defs"),
           "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
           "--event-handlers", "console_direct-",
           "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}"]
    res = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, f"colcon build failed:\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
    install = ws / "install"
    # what sourcing install/setup.bash sets for these two packages
    site = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"
    run_env = dict(os.environ)
    run_env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [str(install / "mcem_ros"), str(install / "mcem_msgs"), str(VENV_PREFIX)])
    run_env["PYTHONPATH"] = os.pathsep.join(
        [str(install / "mcem_ros" / site), str(install / "mcem_msgs" / site)])
    return install, run_env


@pytest.mark.slow
def test_colcon_build_installs_every_executable_where_ros2_run_looks(workspace):
    install, env = workspace
    nodes = _declared_nodes()
    assert {"tilt_estimator", "helicopter_sim", "robba_sim", "mdp2d_sim"} <= set(nodes)
    # ros2 run: prefix = ament_index_python.get_package_prefix(pkg); exe = prefix/lib/pkg/<exe>
    code = ("import json; from ament_index_python.packages import get_package_prefix as g; "
            "print(json.dumps([g('mcem_ros'), g('mcem_msgs')]))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60, check=True, cwd=install).stdout
    prefix, msgs_prefix = (Path(p) for p in __import__("json").loads(out))
    assert prefix == install / "mcem_ros" and msgs_prefix == install / "mcem_msgs"
    for exe in nodes:
        path = prefix / "lib" / "mcem_ros" / exe
        assert path.is_file(), f"{exe}: {path} missing"
        assert os.access(path, os.X_OK), f"{exe}: {path} not executable"
    for exe in ("tilt_estimator", "robba_sim"):
        res = subprocess.run([str(prefix / "lib" / "mcem_ros" / exe), "--help"], env=env,
                             capture_output=True, text=True, timeout=60, cwd=install)
        assert res.returncode == 0, (exe, res.stdout, res.stderr)
        assert f"usage: {exe}" in res.stdout
    # the installed code runs (not the source tree), and finds its installed config
    code = ("import mcem_ros, sim_nodes.robba_sim as r; print(mcem_ros.__file__); "
            "print(r.default_params_file())")
    mod_file, params = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                      text=True, timeout=60, check=True, cwd=install).stdout.split()
    assert Path(mod_file).is_relative_to(install / "mcem_ros")
    assert Path(params) == prefix / "share" / "mcem_ros" / "config" / "robba_model.yaml"
    for cfg in ("mdp2d.yaml", "helicopter.yaml", "robba.yaml", "robba_model.yaml"):
        assert (prefix / "share" / "mcem_ros" / "config" / cfg).is_file(), cfg
