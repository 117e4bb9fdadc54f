"""The package's layers: each subpackage imports only the layers below it, the math imports no ROS,
and no module imports another that imports it back, by any kind of import."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: the layers, lowest first (docs/architecture.md); a module may import its own subpackage and
#: the layers below its own, never one above
LAYERS = (
    ("mcem_ros.core",),
    ("mcem_ros.models",),
    ("mcem_ros.learning",),
    ("mcem_ros.control",),
    ("mcem_ros.interfaces",),
    ("mcem_ros.bag",),
    ("mcem_ros.nodes",),
    ("mcem_ros.driver",),  # the driver kit: on the nodes' shared helpers, under the simulators
    ("sim_nodes",),
    ("mcem_ros.app", "mcem_ros.experiments"),
    ("mcem_ros.cli",),
)
#: the math: plain numpy/numba, tested without DDS
MATH = ("mcem_ros.core", "mcem_ros.models", "mcem_ros.learning", "mcem_ros.control")
FORBIDDEN_IN_MATH = ("rclpy", "rosidl_runtime_py", "foxglove", "matplotlib", "mcem_msgs")


def _modules():
    """{module name: source path} of mcem_ros and sim_nodes."""
    out = {}
    for top in ("mcem_ros", "sim_nodes"):
        for path in (REPO / top).rglob("*.py"):
            rel = path.relative_to(REPO).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def imports(name: str):
    """Every module ``name`` imports, at any place in its source: module level, inside functions,
    under ``if TYPE_CHECKING``, and ``from pkg import module`` as the module."""
    path = MODULES[name]
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            for alias in node.names:
                full = f"{base}.{alias.name}"
                found.add(full if full in MODULES else base)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return found


def layer_of(name: str) -> int:
    for i, group in enumerate(LAYERS):
        if any(name == g or name.startswith(g + ".") for g in group):
            return i
    return -1


def subpackage(name: str) -> str:
    for group in LAYERS:
        for g in group:
            if name == g or name.startswith(g + "."):
                return g
    return name


def test_every_module_belongs_to_a_layer():
    loose = [m for m in MODULES if layer_of(m) < 0 and m not in ("mcem_ros", "sim_nodes")]
    assert not loose, f"modules outside the layers of docs/architecture.md: {loose}"


def test_imports_go_down_the_layers_only():
    bad = []
    for m in MODULES:
        lm = layer_of(m)
        for d in imports(m):
            if d.split(".")[0] not in ("mcem_ros", "sim_nodes") or d in ("mcem_ros", "sim_nodes"):
                continue
            ld = layer_of(d)
            if ld > lm or (ld == lm and subpackage(d) != subpackage(m)):
                bad.append(f"{m} imports {d}")
    assert not bad, "imports up (or across) the layers:\n" + "\n".join(sorted(bad))


def test_no_import_circle():
    graph = {m: {d for d in imports(m) if d in MODULES and d != m} for m in MODULES}
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2
    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_circle_check_sees_function_level_and_type_checking_imports(tmp_path):
    src = ("from typing import TYPE_CHECKING\n"
           "if TYPE_CHECKING:\n    from mcem_ros.learning.learner import Learner\n"
           "def f():\n    from mcem_ros.nodes import live\n")
    path = tmp_path / "probe.py"
    path.write_text(src)
    MODULES["mcem_ros.core.probe"] = path
    try:
        found = imports("mcem_ros.core.probe")
    finally:
        del MODULES["mcem_ros.core.probe"]
    assert {"mcem_ros.learning.learner", "mcem_ros.nodes.live"} <= found


@pytest.mark.parametrize("forbidden", FORBIDDEN_IN_MATH)
def test_the_math_imports_no_ros_foxglove_or_matplotlib(forbidden):
    """Statically (any import in the source) and at run time (importing every math module and
    building every task's model loads none of them)."""
    for m in MODULES:
        if subpackage(m) in MATH:
            bad = [d for d in imports(m) if d.split(".")[0] == forbidden]
            assert not bad, f"{m} imports {bad}"


def test_the_math_imports_without_ros_at_run_time():
    math = sorted(m for m in MODULES if subpackage(m) in MATH)
    code = ("import importlib, sys\n"
            f"for m in {math!r}: importlib.import_module(m)\n"
            "import mcem_ros.learning.tasks as t\n"
            "[t.get_task(n).make_model() for n in t.TASKS if t.get_task(n).has_model]\n"
            f"bad = [m for m in sys.modules if m.split('.')[0] in {FORBIDDEN_IN_MATH!r}]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_each_subpackage_says_what_belongs_there():
    for group in LAYERS:
        for g in group:
            path = REPO / g.replace(".", "/") / "__init__.py"
            if not path.exists():
                continue
            doc = ast.get_docstring(ast.parse(path.read_text()))
            assert doc and "import" in doc, f"{path}: a docstring that says what belongs and what it imports"
