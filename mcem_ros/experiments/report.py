"""Markdown tables of a finished run's summary.json (for docs/results.md)."""
from __future__ import annotations

import json
import sys
from typing import Any


def final_value_table(summary: dict[str, Any], metric: str | None = None, digits: int = 3) -> str:
    """Method | start | final mean ± sd (min..max) | final - MCEM (mean ± se, wins) per method."""
    by_metric = summary.get("final_by_metric", {})
    if metric is not None and metric not in by_metric:
        raise ValueError(f"metric {metric!r} is not in this summary (allowed: {', '.join(by_metric) or 'none'})")
    table = summary["final"] if metric is None else by_metric[metric]
    labels = {m["key"]: m["label"] for m in summary.get("methods", [])}
    f = f"{{:.{digits}f}}"
    lines = ["| method | start | final (mean ± sd, min..max) | final − MCEM (mean ± se) | seeds better than MCEM |",
             "|---|---|---|---|---|"]
    for key, t in table.items():
        fin = t["final"]
        d = t.get("minus_mcem")
        diff = f"{f.format(d['mean'])} ± {f.format(d['se'])}" if d else "—"
        wins = f"{t['wins_vs_mcem']}/{d['n']}" if d else "—"
        lines.append(f"| {labels.get(key, key)} | {f.format(t['start']['mean'])} | "
                     f"{f.format(fin['mean'])} ± {f.format(fin['std'])} "
                     f"({f.format(fin['min'])}..{f.format(fin['max'])}) | "
                     f"{diff} | {wins} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print("usage: python -m mcem_ros.experiments.report SUMMARY_JSON [METRIC]", file=sys.stderr)
        return 2
    try:
        with open(argv[0]) as fh:
            summary = json.load(fh)
        print(final_value_table(summary, argv[1] if len(argv) > 1 else None))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"error: {argv[0]}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
