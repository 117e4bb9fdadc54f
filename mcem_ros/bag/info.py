"""Summary of bags: topics and counts, episodes and steps, theta per iteration, mean returns."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mcem_ros.bag.reader import Bag, bag_metadata, check_schemas, decode, split_topic
from mcem_ros.bag.reconstruct import EPISODE_TOPICS, choose_run, open_bags, reconstruct_bags, runs_in_bag
from mcem_ros.bag.types import TOPIC_TYPES


def metadata_counts(path: Path | str) -> dict[str, int]:
    """Per-topic message counts claimed by a bag folder's metadata.yaml ({} when absent)."""
    info = bag_metadata(path)
    return {t["topic_metadata"]["name"]: int(t["message_count"])
            for t in info.get("topics_with_message_count", [])}


def _bag_entry(bag: Bag) -> dict[str, Any]:
    topics = bag.topics
    meta = metadata_counts(bag.path) if bag.path.is_dir() else {}
    return {
        "path": str(bag.path),
        "files": [str(f.path) for f in bag.files],
        "truncated": bag.truncated,
        "missing": list(bag.missing),
        "damaged": bag.damaged,
        "metadata_yaml": bool(meta),
        "metadata_counts_match": (None if not meta
                                  else not bag.missing and meta == {t: i.count for t, i in topics.items()}),
    }


def bag_info(paths: Sequence[Path | str] | Path | str, run: str | None = None) -> dict[str, Any]:
    """Everything `mcem bag info` prints, as a dict (JSON-serializable).

    Episodes and updates are those of run ``run`` (None: the bags' only run; with several runs
    and none chosen only the list of runs and the topics are given).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise ValueError("paths: at least one bag is required")
    bags, empty = open_bags(paths)
    topics: dict[str, dict[str, Any]] = {}
    for bag in bags:
        check_schemas(bag, TOPIC_TYPES)
        for name, info in bag.topics.items():
            entry = topics.setdefault(name, {"type": info.msgtype, "count": 0})
            entry["count"] += info.count
    episodes, skipped = [], []
    can_rebuild = all(any(split_topic(t)[1] == n for b in bags for t in b.topics)
                      for n in EPISODE_TOPICS)
    runs: dict[str, int] = {}
    for bag in bags:
        for r, c in (runs_in_bag(bag) if can_rebuild else {}).items():
            runs[r] = runs.get(r, 0) + c
    chosen = run
    if can_rebuild and (run is not None or len([r for r in runs if r]) <= 1):
        chosen = choose_run(bags, run)
    else:
        can_rebuild = False
    if can_rebuild:
        # an episode recorded in several segments (run again after a resume) counts once
        rec = reconstruct_bags(bags, chosen or "")
        episodes, skipped = rec.episodes, rec.skipped
    per_it: dict[int, dict[str, Any]] = {}
    for ep in episodes:
        it = per_it.setdefault(ep.iteration, {"iteration": ep.iteration, "episodes": 0, "steps": 0,
                                              "theta": ep.theta.tolist(),
                                              "sigma": ep.sigma.tolist(), "_ret": []})
        it["episodes"] += 1
        it["steps"] += ep.length
        it["_ret"].append(float(np.sum(ep.r)))
    iterations: list[dict[str, Any]] = []
    for k in sorted(per_it):
        it = per_it[k]
        rets = it.pop("_ret")
        it["mean_return"] = float(np.mean(rets))
        it["mean_length"] = it["steps"] / it["episodes"]
        iterations.append(it)
    stats: dict[int, dict[str, Any]] = {}  #: iteration -> its last recorded stats
    for bag in bags:
        stat_topics = [t for t in bag.topics if split_topic(t)[1] == "stats"]
        for m in bag.messages(stat_topics):
            s = decode(m)
            if getattr(s, "run_id", "") and chosen is not None and s.run_id != chosen:
                continue
            stats[int(s.iteration)] = {
                "iteration": int(s.iteration), "episodes": int(s.episodes), "reused": int(s.reused),
                "ess": float(s.ess), "mean_return": float(s.mean_return), "theta": list(s.theta),
                "updated": bool(s.updated), "reason": s.reason}
    counts: dict[str, int] = {}
    for s in skipped:
        counts[s.kind.value] = counts.get(s.kind.value, 0) + 1
    return {
        "bags": [_bag_entry(b) for b in bags],
        "empty_segments": empty,
        "messages": sum(t["count"] for t in topics.values()),
        "topics": dict(sorted(topics.items())),
        "workers": sorted({e.worker for e in episodes}),
        "episodes": len(episodes),
        "steps": int(sum(e.length for e in episodes)),
        "terminal": int(sum(e.terminal for e in episodes)),
        "skipped": counts,
        "iterations": iterations,
        "stats": [stats[k] for k in sorted(stats)],
        "episodes_rebuilt": can_rebuild,
        "runs": dict(sorted(runs.items())),
        "run": chosen,
    }


def _vec(v: Sequence[float], n: int = 8) -> str:
    s = ", ".join(f"{x:.6g}" for x in v[:n])
    return f"[{s}{', ...' if len(v) > n else ''}]"


def format_bag_info(info: dict[str, Any]) -> str:
    """Human-readable text of :func:`bag_info`."""
    lines: list[str] = []
    for b in info["bags"]:
        state = "TRUNCATED (no footer; complete chunks read)" if b["truncated"] else "complete"
        if b.get("missing"):
            state = f"INCOMPLETE ({len(b['missing'])} file(s) that metadata.yaml lists are missing)"
        meta = {None: "no metadata.yaml", True: "metadata.yaml counts match",
                False: "metadata.yaml counts DIFFER"}[b["metadata_counts_match"]]
        lines.append(f"bag {b['path']}: {state}, {meta}")
        lines.extend(f"  {line}" for line in b["damaged"])
    lines.extend(info.get("empty_segments", []))
    lines.append(f"messages: {info['messages']}")
    lines.append("topics:")
    width = max((len(t) for t in info["topics"]), default=0)
    for name, t in info["topics"].items():
        lines.append(f"  {name:<{width}}  {t['count']:>8}  {t['type']}")
    named = {r: c for r, c in info.get("runs", {}).items() if r}
    if named:
        lines.append("runs: " + ", ".join(f"{r} ({c} episodes)" for r, c in named.items()))
    if not info["episodes_rebuilt"]:
        why = ("several runs: choose one with --run" if len(named) > 1
               else "steps/reward/episode/policy topics not all present")
        lines.append(f"episodes: not rebuilt ({why})")
        return "\n".join(lines)
    skipped = ", ".join(f"{k}: {v}" for k, v in sorted(info["skipped"].items())) or "none"
    lines.append(f"episodes: {info['episodes']} complete ({info['terminal']} terminal), "
                 f"{info['steps']} steps; skipped: {skipped}")
    if info["workers"]:
        lines.append(f"workers: {', '.join(info['workers'])}")
    if info["iterations"]:
        lines.append("iterations (from the episodes):")
        for it in info["iterations"]:
            lines.append(f"  {it['iteration']:>4}: {it['episodes']:>5} episodes, mean length "
                         f"{it['mean_length']:.1f}, mean return {it['mean_return']:.6g}, "
                         f"theta {_vec(it['theta'])}")
    if info["stats"]:
        lines.append("updates (from stats):")
        for s in info["stats"]:
            note = "" if s["updated"] else f" (kept: {s['reason']})"
            lines.append(f"  {s['iteration']:>4}: ess {s['ess']:.1f} of {s['episodes']}+"
                         f"{s['reused']}, mean return {s['mean_return']:.6g}, theta "
                         f"{_vec(s['theta'])}{note}")
    return "\n".join(lines)
