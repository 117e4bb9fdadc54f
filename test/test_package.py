"""The core library stays free of ROS: it imports without rclpy."""
from __future__ import annotations

import subprocess
import sys

CORE = ["mcem_ros.schedules", "mcem_ros.policy", "mcem_ros.rewards", "mcem_ros.mstep",
        "mcem_ros.importance", "mcem_ros.learner", "mcem_ros.rollout", "mcem_ros.episode",
        "mcem_ros.seeding", "mcem_ros.assembly", "mcem_ros.control", "mcem_ros.tasks",
        "mcem_ros.config", "mcem_ros.settings", "mcem_ros.sigma", "mcem_ros.selection",
        "mcem_ros.checkpoint", "mcem_ros.cmaes", "mcem_ros.runscope", "mcem_ros.msgs",
        "mcem_ros.estimated", "mcem_ros.bag.reader", "mcem_ros.bag.reconstruct",
        "mcem_ros.bag.offline", "mcem_ros.bag.info", "mcem_ros.models.mdp2d", "mcem_ros.models.helicopter",
        "mcem_ros.models.robba", "mcem_ros.models.robba_sensors", "mcem_ros.models.estimation"]


def test_core_modules_do_not_import_rclpy():
    code = ("import importlib, sys\n"
            f"for m in {CORE!r}: importlib.import_module(m)\n"
            "import mcem_ros.tasks as t\n"
            "[t.get_task(n).make_model() for n in t.TASKS]\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def _module_imports(root):
    """{module: modules of the package it imports at module level} (imports inside functions,
    which run later, do not count)."""
    import ast
    graph = {}
    for path in root.rglob("*.py"):
        rel = path.relative_to(root.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        pkg = name if rel.name == "__init__" else name.rpartition(".")[0]
        deps = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = pkg.split(".")
                    parts = parts[: len(parts) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                for alias in node.names:
                    deps.add(f"{base}.{alias.name}" if f"{base}.{alias.name}".replace(".", "/") and
                             (root.parent / (f"{base}.{alias.name}".replace(".", "/") + ".py")).exists()
                             else base)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d.startswith(root.name) and d != name}
    return graph


def test_no_import_circle():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "mcem_ros"
    graph = _module_imports(root)
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d in graph and d not in state:
                visit(d)
        stack.pop()
        state[m] = 2
    for m in sorted(graph):
        if m not in state:
            visit(m)
