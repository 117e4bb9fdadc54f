"""The run folder of `mcem run`: run.json, stats.csv/json, curve.png, theta.yaml, theta_best.yaml,
bag segments.

Nothing in a run folder is ever truncated: stats are rewritten atomically (temporary file and
rename) with every earlier row kept, after every iteration, so a run stopped by any signal,
SIGKILL included, keeps every finished iteration. Bags live in ``<bags>/<run name>_<run id>/``,
one segment ``000``, ``001``, ... per start of the run; the run folder's ``bag`` link points there.
"""
from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mcem_ros.bag.offline import theta_yaml
from mcem_ros.core.config import ConfigError
from mcem_ros.core.episode import IterationResult
from mcem_ros.core.runscope import check_run_id
from mcem_ros.interfaces.msgs import result_row
from mcem_ros.learning.checkpoint import read_meta

RUN_FILE = "run.json"
CHECKPOINT = "checkpoint.npz"
LOCK_FILE = "run.lock"  #: held (flock) by the `mcem run` that runs the folder
_UMASK = os.umask(0)
os.umask(_UMASK)
STATS_COLUMNS = ("iteration", "episodes", "reused", "dropped", "mean_return",
                 "mean_discounted_return", "mean_native_return", "ess", "value", "updated", "clipped",
                 "reason", "theta", "sigma")


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def make_folders(path: Path) -> Path | None:
    """mkdir -p ``path``; the outermost folder this call created (None: all of them existed,
    or another process created them meanwhile)."""
    missing, p = [], path.absolute()
    while not p.exists():
        missing.append(p)
        p = p.parent
    first = None
    for q in reversed(missing):
        try:
            q.mkdir()
        except FileExistsError:
            continue
        first = first or q
    return first


class RunLock:
    """A run folder held by one `mcem run` for the run's life: an exclusive flock on its
    run.lock, so that a second start with the same --out, or a second --resume of a run that
    goes on, is refused with one line."""

    def __init__(self, path: Path, fd: int, made: Path | None, made_file: bool,
                 previous: bytes = b"") -> None:
        self.path, self.fd = path, fd
        self.made = made  #: the outermost folder the lock created for the run folder
        self.made_file = made_file  #: the lock file did not exist before
        self.previous = previous  #: what the lock file held before (the pid of the last start)

    @classmethod
    def take(cls, out: Path, flag: str) -> RunLock:
        """Create ``out`` if needed and hold it; ConfigError naming ``flag`` when it is held."""

        path, made = out / LOCK_FILE, None
        for _ in range(20):  # a start that failed may remove the folder while we open the lock
            made = make_folders(out) or made
            made_file = not os.path.lexists(path)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                held = os.read(fd, 32).decode(errors="replace").strip()
                os.close(fd)
                raise ConfigError(f"{flag} {out}: the run folder is in use by another `mcem run`"
                                  f"{f' (pid {held})' if held.isdigit() else ''}; wait until it "
                                  f"has ended") from None
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                previous = os.read(fd, 64)
                os.lseek(fd, 0, os.SEEK_SET)
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                return cls(path, fd, made, made_file, previous)
            os.close(fd)
        raise ConfigError(f"{flag} {out}: could not hold the run folder (it keeps disappearing)")

    def release(self, remove: bool = False) -> None:
        """Let go of the folder (``remove``: the lock file too, while still held)."""
        if self.fd < 0:
            return
        if remove:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
        os.close(self.fd)
        self.fd = -1


class StartRecord:
    """What one start of a run changes, so that a start that fails can undo it: the folders it
    created, the entries it adds to the run folder, and run.json as it was. Made right after
    the run folder is held (:class:`RunLock`)."""

    def __init__(self, out: Path, lock: RunLock) -> None:
        self.out, self.lock = out, lock
        self.created = [lock.made] if lock.made is not None else []
        self.entries = set(out.iterdir())
        f = out / RUN_FILE
        self.run_json = f.read_text("utf8") if f.is_file() else None
        self.undone = False

    def made_folders(self, path: Path) -> None:
        """mkdir -p ``path``, remembering what it created."""
        made = make_folders(path)
        if made is not None:
            self.created.append(made)

    def undo(self, also: list[Path]) -> None:
        """Remove what this start created (and the folders in ``also``); restore run.json."""
        self.undone = True
        for p in self.created + also:
            shutil.rmtree(p, ignore_errors=True)
        if not self.out.is_dir():
            return
        for p in set(self.out.iterdir()) - self.entries:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        if self.run_json is not None:
            atomic_write(self.out / RUN_FILE, self.run_json)
        if self.lock.made_file:
            self.lock.release(remove=True)
        elif self.lock.fd >= 0:
            os.lseek(self.lock.fd, 0, os.SEEK_SET)
            os.ftruncate(self.lock.fd, 0)
            os.write(self.lock.fd, self.lock.previous)


def is_run_folder(path: Path) -> bool:
    """True when ``path`` holds a run of `mcem run` (its run.json or checkpoint)."""
    return (path / RUN_FILE).is_file() or (path / CHECKPOINT).is_file()


def read_run(path: Path) -> dict[str, Any]:
    """run.json of a run folder; ValueError naming the folder when it is not one."""
    f = path / RUN_FILE
    if not f.is_file():
        raise ValueError(f"--resume {path}: not a run folder of mcem run (no {RUN_FILE})")
    try:
        doc = json.loads(f.read_text("utf8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"--resume {path}: {RUN_FILE} is damaged ({exc})") from None
    if not isinstance(doc, dict) or "run_id" not in doc or "cfg" not in doc:
        raise ValueError(f"--resume {path}: {RUN_FILE} lacks run_id/cfg")
    check_run_id(doc["run_id"], f"--resume {path}: {RUN_FILE} run_id")
    return doc


def write_run(path: Path, doc: dict[str, Any]) -> None:
    """Write the run description ``doc`` into run folder ``path`` atomically."""
    atomic_write(path / RUN_FILE, json.dumps(doc, indent=1, sort_keys=True))


def read_stats(path: Path) -> dict[str, Any]:
    """A run folder's stats.json ({} when there is none); ValueError when it is damaged."""
    f = path / "stats.json"
    if not f.is_file():
        return {}
    try:
        doc = json.loads(f.read_text("utf8"))
        if not isinstance(doc, dict) or not isinstance(doc.get("iterations", []), list):
            raise ValueError("no list of iterations")
        return doc
    except (json.JSONDecodeError, ValueError) as exc:
        raise ValueError(f"{f} is damaged ({exc}); it is left as it is") from None


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The iteration rows already in a run folder's stats.json ([] when there are none)."""
    return list(read_stats(path).get("iterations", []))


def check_checkpoint_kept(path: Path) -> None:
    """ValueError naming the missing file when a run folder whose run has learned (stats.json
    rows, theta.yaml) lacks its checkpoint: a resume would start over and lose them."""
    if (path / CHECKPOINT).exists():
        return
    rows = read_stats(path).get("iterations", [])
    if rows or (path / "theta.yaml").exists():
        what = f"{len(rows)} iteration(s) in stats.json" if rows else "a theta.yaml"
        raise ValueError(f"--resume {path}: {path / CHECKPOINT} is missing, but the run has {what}; "
                         f"put the checkpoint back, or start a new run (mcem run CONFIG --out NEW)")


def checkpoint_results(path: Path) -> tuple[int, list[IterationResult] | None]:
    """The iterations a run folder's checkpoint holds (0 without one: nothing was learned) and
    their results (None from a checkpoint that keeps none); ValueError when it is damaged."""
    f = path / CHECKPOINT
    if not f.exists():
        return 0, []
    try:
        meta = read_meta(f)
        done = int(meta["iteration"])
        results = meta.get("results")
        return done, (None if results is None else [IterationResult.from_dict(r) for r in results])
    except Exception as exc:  # numpy, zipfile and json each raise their own
        raise ValueError(f"{f} is damaged ({' '.join(str(exc).split())}); it is left as it is") from None


def resumed_rows(rows: list[dict[str, Any]], done: int, results: list[IterationResult] | None,
                 value: Callable[[Any], float | None]) -> list[dict[str, Any]]:
    """The stats rows of a run whose checkpoint holds ``done`` iterations: the checkpoint is the
    truth. One row per iteration 0..done-1 and none beyond (a kill after the checkpoint and
    before its row, or a row counted twice): a row already in the folder stays when its theta is
    the checkpoint's, a missing or different one is rebuilt from the checkpoint's result
    (``value``: the value of a theta)."""
    have: dict[int, dict[str, Any]] = {}
    for r in rows:
        if isinstance(r.get("iteration"), int) and 0 <= r["iteration"] < done:
            have.setdefault(r["iteration"], r)
    out = []
    for k in range(done):
        row = have.get(k)
        res = results[k] if results is not None and k < len(results) else None
        if res is not None and res.iteration == k:
            rebuilt = result_row(res)
            if row is None or row.get("theta") != rebuilt["theta"]:
                row = dict(rebuilt, value=value(rebuilt["theta"]))
        if row is not None:
            out.append(row)
    return out


def bag_root(bags: Path, out: Path, run_id: str) -> Path:
    """Where the bag segments of run ``run_id`` (run folder ``out``) are recorded (a run id
    that is not a valid one never makes a path)."""
    return bags / f"{out.resolve().name}_{check_run_id(run_id)}"


def next_segment(root: Path) -> Path:
    """A new segment folder name under ``root``: 000, 001, ... (never an existing one)."""
    k = 0
    while (root / f"{k:03d}").exists():
        k += 1
    return root / f"{k:03d}"


def segments(root: Path) -> list[Path]:
    """The recorded segments of a run's bag folder, in order."""
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name.isdigit())


def resumed_bag_root(out: Path, doc: dict[str, Any]) -> Path | None:
    """Where a resumed run's bags are: the bag folder run.json names, else the one the run
    folder's ``bag`` link points to (a moved run folder keeps its bags there), if it exists
    (None: neither exists; the run records into a new bag folder)."""
    named = doc.get("bag_folder")
    if isinstance(named, str) and named and Path(named).is_dir():
        return Path(named)
    link = out / "bag"
    if link.is_symlink() and link.resolve().is_dir():
        return link.resolve()
    return None


def run_segments(root: Path, previous: Any = ()) -> list[Path]:
    """Every recorded segment of a run: those run.json listed before (``previous``) that still
    exist, and those under ``root``, in order, each once."""
    out: list[Path] = []
    seen = set()
    for p in [Path(x) for x in (previous if isinstance(previous, list) else []) if isinstance(x, str)] + segments(root):
        key = p.resolve()
        if p.is_dir() and key not in seen:
            seen.add(key)
            out.append(p)
    return out


def link_bags(out: Path, root: Path) -> None:
    """``out/bag`` -> the run's bag folder (relative when possible)."""
    link = out / "bag"
    try:
        target = os.path.relpath(root.resolve(), out.resolve())
    except ValueError:
        target = str(root.resolve())
    if link.is_symlink():
        if os.readlink(link) == target:
            return
        link.unlink()
    elif link.exists():
        return  # an older run folder with the bag inside: left as it is
    os.symlink(target, link, target_is_directory=True)


def write_stats(out: Path, meta: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    """stats.json and stats.csv with all rows (atomically)."""
    atomic_write(out / "stats.json", json.dumps(dict(meta, iterations=rows), indent=1))
    buf = io.StringIO()
    w = csv.writer(buf)
    # a run without a batch model (or without evaluation) has no value of theta: no such column
    # the task's own (untransformed) return, when the learner maps the rewards (reward_transform)
    columns = [c for c in STATS_COLUMNS if c not in ("value", "mean_native_return") or any(c in r for r in rows)]
    w.writerow(columns)
    for r in rows:
        w.writerow([" ".join(f"{v:.6g}" for v in r[c]) if c in ("theta", "sigma") and c in r
                    else r.get(c) for c in columns])
    atomic_write(out / "stats.csv", buf.getvalue())


def checkpoint_best(path: Path) -> tuple[list[float], int] | None:
    """(theta_best, its iteration) that a run folder's checkpoint names (None: no checkpoint, or
    one of a learner that keeps none, e.g. CMA-ES, or none chosen yet)."""
    f = path / CHECKPOINT
    if not f.exists():
        return None
    with np.load(f, allow_pickle=False) as z:
        if "theta_best" not in z.files:
            return None
        meta = json.loads(str(z["meta_json"]))
        best = [float(v) for v in z["theta_best"]]
    k = int(meta.get("iteration_best", -1))
    return None if k < 0 else (best, k)


def write_theta(out: Path, rows: list[dict[str, Any]]) -> None:
    """theta.yaml: the last theta as a parameter file; theta_best.yaml: the theta the checkpoint
    names as the best by its importance-weighted value estimate."""
    if rows:
        atomic_write(out / "theta.yaml", theta_yaml(rows[-1]["theta"]))
    best = checkpoint_best(out)
    if best is not None:
        atomic_write(out / "theta_best.yaml", theta_yaml(best[0]))


def deploy_line(best: tuple[list[float], int], rows: list[dict[str, Any]],
                theta0_value: float | None) -> str:
    """The line `mcem run` ends with: the value of the last theta (theta.yaml) and of the theta
    of iteration k that the checkpoint names as the best estimated (theta_best.yaml), from the
    rows' value column (row k holds the value of the theta update k produced)."""
    theta, k = best
    values = {int(r["iteration"]) + 1: r.get("value") for r in rows}
    values[0] = theta0_value
    v_best, v_last = values.get(k), rows[-1].get("value") if rows else None

    def fmt(v: Any) -> str:
        return "" if v is None else f", value {v:.4g}"
    # theta k is the one update k - 1 produced: the "iteration k - 1" line printed it
    which = f"the theta of iteration {k - 1}" if k >= 1 else "theta0 (before iteration 0)"
    return (f"theta.yaml: the last theta{fmt(v_last)}; theta_best.yaml: the best estimated, "
            f"{which}{fmt(v_best)} {[round(float(x), 4) for x in theta]}")


def plot_curve(path: Path, rows: list[dict[str, Any]], theta0_value: float | None,
               task: str) -> None:
    """curve.png: mean discounted return per iteration (and the value of each theta)."""
    if not rows:
        return
    import matplotlib  # matplotlib: only when a curve is drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a curve is drawn
    it = [r["iteration"] + 1 for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(it, [r["mean_discounted_return"] for r in rows], "o-",
            label="mean discounted return (episodes)")
    if not any("value" in r for r in rows):  # no batch model: the returns are what there is
        ax.plot(it, [r["mean_return"] for r in rows], "^-", label="mean return (episodes)")
    elif all(r.get("value") is not None for r in rows):
        first = [0] if theta0_value is not None else []
        ax.plot(first + it, ([theta0_value] if first else []) + [r["value"] for r in rows], "s-",
                label="value of deterministic theta")
    ax.set_xlabel("iteration")
    ax.set_ylabel("value" if any("value" in r for r in rows) else "return")
    ax.set_title(f"mcem run: {task}")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def finite_or_none(v: Any) -> Any:
    """JSON has no NaN: non-finite floats become None."""
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v
