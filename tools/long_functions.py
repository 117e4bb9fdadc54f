"""Functions longer than a limit (default 80 lines, decorators and docstring included) in the
package, the simulators, bench and tools: ``python tools/long_functions.py [--limit N]``."""
from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("mcem_ros", "sim_nodes", "bench", "tools")


def functions(path: Path) -> Iterator[tuple[str, int, int]]:
    """(qualified name, first line, length in lines) of every function in ``path``."""
    tree = ast.parse(path.read_text())

    def walk(node: ast.AST, prefix: str) -> Iterator[tuple[str, int, int]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                end = child.end_lineno or child.lineno
                yield f"{prefix}{child.name}", first, end - first + 1
                yield from walk(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, f"{prefix}{child.name}.")
    yield from walk(tree, "")


def long_functions(limit: int) -> list[tuple[int, str]]:
    """(length, 'path:line name') of the functions over ``limit`` lines, longest first."""
    out = []
    for folder in FOLDERS:
        for path in sorted((REPO / folder).rglob("*.py")):
            for name, line, n in functions(path):
                if n > limit:
                    out.append((n, f"{path.relative_to(REPO)}:{line} {name}"))
    return sorted(out, reverse=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--limit", type=int, default=80)
    ap.add_argument("--top", type=int, default=0, help="also list the N longest functions")
    args = ap.parse_args(argv)
    over = long_functions(args.limit)
    for n, where in over:
        print(f"{n:4d} {where}")
    if args.top:
        print(f"-- the {args.top} longest:")
        for n, where in long_functions(0)[:args.top]:
            print(f"{n:4d} {where}")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
