"""`mcem run` under real conditions: runs sharing a domain, signals, resume, a worker lost."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
from pathlib import Path
from typing import Dict, List

import pytest

from conftest import REPO, wait_for
from mcem_ros.bag.info import bag_info
from mcem_ros.control.assembly import DropKind
from mcem_ros.bag.reconstruct import reconstruct
from mcem_ros.core.config import ConfigError
from mcem_ros.app.run import RunPlan, run_stack
from mcem_ros.core.runscope import RunScope
from helpers import SHORT_LEASE, batch_thetas, run_args

CONFIG = str(REPO / "config" / "mdp2d.yaml")
SMALL = ["--set", "learner.episodes_per_iteration=20", "--set", "mcem_run.evaluation={runs: 0}"]


def _thetas(out: Path) -> List[List[float]]:
    return [r["theta"] for r in json.loads((out / "stats.json").read_text())["iterations"]]


def _run_pids(marker: str) -> List[int]:
    """Processes whose command line contains ``marker`` (a path unique to one run)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            pids.append(int(d.name))
    return pids


def _kill_all(pids: List[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_run_scope_acts_on_its_own_run_and_warns_once_per_foreign_run():
    said: List[str] = []
    scope = RunScope("a", warn=said.append)
    assert scope.accepts("a") and scope.accepts("")  # own and unscoped messages
    assert not scope.accepts("b") and not scope.accepts("b") and not scope.accepts("c")
    assert len(said) == 2 and "'b'" in said[0] and "'c'" in said[1] and scope.ignored == 3
    follower = RunScope("", adopt=True)
    assert follower.accepts("x") and follower.own == "x" and not follower.accepts("y")
    anyone = RunScope("")
    assert anyone.accepts("x") and anyone.accepts("y") and anyone.own == ""
    with pytest.raises(ValueError, match="run_id"):
        RunScope("no spaces")


def test_two_runs_on_one_domain_learn_what_they_learn_alone(tmp_path, processes):
    runs = {}
    for seed in (1, 2):
        out = tmp_path / f"run{seed}"
        runs[seed] = (out, processes.python(
            "-m", "mcem_ros.cli", "run", CONFIG, "--iterations", "3", "--seed", str(seed),
            "--out", str(out), "--bags", str(tmp_path / "bags"), "--quiet", *SMALL))
    for seed, (out, proc) in runs.items():
        wait_for(lambda: proc.poll() is not None, 240, f"run {seed} to finish")
        assert proc.returncode == 0, proc.stdout.read()
    ids = set()
    for seed, (out, _) in runs.items():
        # bit for bit the batch learner of its own seed: nothing of the other run got in
        assert _thetas(out) == batch_thetas(3, seed=seed, n=20)
        run_id = json.loads((out / "run.json").read_text())["run_id"]
        info = bag_info([out / "bag"])
        assert set(info["runs"]) == {run_id}, info["runs"]  # the recorder kept only its run
        assert [s["theta"] for s in info["stats"]] == _thetas(out)
        ids.add(run_id)
    assert len(ids) == 2


def test_offline_keeps_runs_of_one_bag_apart(tmp_path):
    from mcem_ros.bag.export import records_for
    from mcem_ros.bag.writer import BagWriter
    from helpers import synthetic_episodes

    a, b = synthetic_episodes(3, seed=1), synthetic_episodes(3, seed=2)
    with BagWriter(tmp_path / "mixed") as w:
        for rid, eps, t0 in (("runa", a, 10**18), ("runb", b, 2 * 10**18)):
            for topic, msgtype, data, stamp in records_for(eps, run_id=rid, start_ns=t0):
                w.write(topic, msgtype, data, stamp)
    with pytest.raises(ValueError, match="2 learning runs: runa .*runb"):
        reconstruct([tmp_path / "mixed"])
    for rid, eps in (("runa", a), ("runb", b)):
        rec = reconstruct([tmp_path / "mixed"], run=rid)
        assert rec.run_id == rid
        assert [e.r.tolist() for e in rec.episodes] == [e.r.tolist() for e in eps]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_processes_die_with_the_parent(tmp_path, processes, sig):
    out = tmp_path / "run"
    marker = str(out / "params.yaml")
    proc = processes.python("-m", "mcem_ros.cli", "run", CONFIG, "--processes", "--iterations",
                            "100", "--out", str(out), "--bags", str(tmp_path / "bags"), "--quiet",
                            *SMALL)
    try:
        wait_for(lambda: (out / "checkpoint.npz").exists() or proc.poll() is not None, 120,
                 "the first iteration")
        assert proc.poll() is None, proc.stdout.read()
        children = _run_pids(marker)
        assert len(children) >= 4, children  # learner, sim, controller, recorder
        os.kill(proc.pid, sig)
        # (mcem run gives its nodes 10 s to stop cleanly before SIGKILL; on this loaded 2-core
        # machine a clean stop took 4.5-9.5 s)
        wait_for(lambda: not _run_pids(marker), 30, "every node process of the run to end")
        proc.wait(10)
        if sig == signal.SIGTERM:
            assert proc.returncode == 143
            assert len(json.loads((out / "stats.json").read_text())["iterations"]) >= 1
        # the bag was closed by the recorder itself (SIGTERM from the kernel on SIGKILL too)
        assert any((out / "bag" / "000").glob("*.mcap"))
    finally:
        _kill_all(_run_pids(marker))


def _digests(folder: Path) -> Dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_resume_keeps_every_row_and_bag_and_continues(tmp_path):
    out = tmp_path / "run"
    small = ["learner.episodes_per_iteration=20", "mcem_run.evaluation={runs: 0}"]
    assert run_stack(RunPlan.from_args(run_args(out, iterations=2, no_bag=False, set=small))) == 0
    rows_before = json.loads((out / "stats.json").read_text())["iterations"]
    bag_dir = (out / "bag").resolve()
    first_segment = _digests(bag_dir / "000")
    with pytest.raises(ConfigError, match="--resume"):  # the same --out is not a new run
        RunPlan.from_args(run_args(out, iterations=4, no_bag=False, set=small))
    with pytest.raises(ConfigError, match="iterations"):
        RunPlan.from_args(run_args(None, config=None, resume=str(out), iterations=2, workers=None))
    resumed = run_args(None, config=None, resume=str(out), iterations=4, no_bag=False, workers=None)
    assert run_stack(RunPlan.from_args(resumed)) == 0
    rows = json.loads((out / "stats.json").read_text())["iterations"]
    assert rows[:2] == rows_before and [r["iteration"] for r in rows] == [0, 1, 2, 3]
    assert _digests(bag_dir / "000") == first_segment  # the first segment is untouched
    assert (bag_dir / "001" / "metadata.yaml").exists()
    csv_lines = (out / "stats.csv").read_text().splitlines()
    assert len(csv_lines) == 5
    # the resumed run is the uninterrupted one
    assert _thetas(out) == batch_thetas(4, n=20)
    rec = reconstruct([out / "bag"])
    assert sorted({e.iteration for e in rec.episodes}) == [0, 1, 2, 3]


def _pid_of(marker: str, *words: str) -> int:
    pids = [p for p in _run_pids(marker)
            if all(w in (Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode())
                   for w in words)]
    return pids[0] if pids else -1


def test_a_lost_worker_hands_its_episodes_on_and_the_run_finishes(tmp_path, processes):
    out = tmp_path / "run"
    marker = str(out / "params.yaml")
    proc = processes.python("-m", "mcem_ros.cli", "run", CONFIG, "--processes", "--workers", "3",
                            "--iterations", "4", "--out", str(out), "--bags", str(tmp_path / "bags"),
                            "--quiet", *SMALL)
    try:
        # stats.json: the first iteration's row (the checkpoint comes first, then its stats)
        wait_for(lambda: (out / "stats.json").exists() or proc.poll() is not None, 120,
                 "the first iteration")
        sim = _pid_of(marker, "sim_nodes.mdp2d_sim", "__ns:=/w1")
        assert sim > 0 and proc.poll() is None, "the run ended before a worker could be killed"
        assert len(json.loads((out / "stats.json").read_text())["iterations"]) < 4
        os.kill(sim, signal.SIGKILL)
        wait_for(lambda: proc.poll() is not None, 240, "the run to finish")
        text = proc.stdout.read()
        assert proc.returncode == 0, text
        assert "worker /w1 lost: mdp2d_sim exited with code -9" in text
        # the lost episode ran again under its id elsewhere: the result is the full run's
        assert _thetas(out) == batch_thetas(4, n=20)
        # nothing of the surviving workers is missing in the bag: an episode of theirs that was
        # not rebuilt was aborted for a reason that says nothing of its policy (e.g. superseded
        # on a slow machine) and ran again under its id; of the killed worker only what had not
        # reached the recorder when it died (its episode in flight, at most)
        rec = reconstruct([out / "bag"])
        rebuilt = {e.episode_id for e in rec.episodes}
        lost = [(s.worker, s.episode_id, s.reason) for s in rec.skipped
                if s.worker != "/w1" and not (s.episode_id in rebuilt and s.kind is DropKind.ABORTED and s.retry)]
        assert lost == []
        assert sum(1 for e in rec.episodes if e.worker != "/w1") >= 4 * 20 * 2 // 3
    finally:
        _kill_all(_run_pids(marker))


def test_sigkill_around_an_iteration_never_loses_or_repeats_a_row(tmp_path, processes):
    """SIGKILL right after the checkpoint of an iteration (before its stats), composed and with
    --processes, and right after a new row (in the next iteration's first episodes); each time
    resumed: at the end one row per iteration, the uninterrupted run's theta bit for bit, and
    every iteration's episodes counted once by `bag info`."""
    from fault_injection import fault_env
    from mcem_ros.learning.learner import Learner

    out, n, total = tmp_path / "run", 10, 6
    small = ["--set", f"learner.episodes_per_iteration={n}", "--set", "mcem_run.evaluation={runs: 0}"]
    first = ["-m", "mcem_ros.cli", "run", CONFIG, "--iterations", str(total), "--out", str(out),
             "--bags", str(tmp_path / "bags"), "--quiet", *small]
    resume = ["-m", "mcem_ros.cli", "run", "--resume", str(out), "--quiet"]

    def rows() -> List[int]:
        try:
            return [r["iteration"] for r in json.loads((out / "stats.json").read_text())["iterations"]]
        except (OSError, ValueError):
            return []

    def start(argv: List[str], kill_after: int = -1):
        env = fault_env(kill_after_checkpoint=str(kill_after)) if kill_after >= 0 else {}
        return processes.python(*argv, env=env)

    for argv, k, code in ((first, 0, -9), (resume + ["--processes"], 2, 1)):
        proc = start(argv, k)
        wait_for(lambda: proc.poll() is not None, 240, f"the kill after checkpoint {k}")
        assert proc.returncode == code, proc.stdout.read()
        assert Learner.load_checkpoint(out / "checkpoint.npz").iteration == k + 1
        assert len(rows()) <= k + 1  # the row of iteration k may be missing: resume rebuilds it
    proc = start(resume)
    wait_for(lambda: len(rows()) >= 5 or proc.poll() is not None, 240, "the row of iteration 4")
    processes.stop(proc, signal.SIGKILL)  # in the first episodes of iteration 5
    assert rows() == list(range(5))
    proc = start(resume + ["--processes"])
    wait_for(lambda: proc.poll() is not None, 240, "the last resume to finish")
    assert proc.returncode == 0, proc.stdout.read()

    assert rows() == list(range(total))
    assert len((out / "stats.csv").read_text().splitlines()) == total + 1
    assert _thetas(out) == batch_thetas(total, n=n)
    info = bag_info([out / "bag"])
    assert [(it["iteration"], it["episodes"]) for it in info["iterations"]] == [(i, n) for i in range(total)]
    assert info["episodes"] == total * n == len(reconstruct([out / "bag"]).episodes)


def test_a_sigterm_as_the_last_iteration_finishes_reports_the_run_complete(tmp_path, processes):
    """SIGTERM to `mcem run --processes` right after the learner wrote the last checkpoint (before
    its stats arrive): the run is complete, so it says 'finished', exits 0, suggests no resume,
    and its folder has every row and the last theta."""
    from fault_injection import fault_env

    out, total = tmp_path / "run", 3
    proc = processes.python("-m", "mcem_ros.cli", "run", CONFIG, "--iterations", str(total), "--out",
                            str(out), "--processes", "--no-bag", "--quiet", "--set",
                            "learner.episodes_per_iteration=5", "--set", "mcem_run.evaluation={runs: 0}",
                            env=fault_env(kill_after_checkpoint=f"{total - 1}:SIGTERM"))
    text = proc.communicate(timeout=240)[0]
    assert proc.returncode == 0, text
    assert f"finished: {total} iteration(s)" in text and "--resume" not in text, text
    rows = json.loads((out / "stats.json").read_text())["iterations"]
    assert [r["iteration"] for r in rows] == list(range(total))
    assert f"theta: {rows[-1]['theta']}" in (out / "theta.yaml").read_text()


@pytest.mark.parametrize("launch", ["composed", "--processes"])
def test_a_full_disk_stops_the_run_with_one_line_naming_the_folder_and_the_resume(tmp_path, processes, launch):
    """The disk fills up as the checkpoint of iteration 1 is written (fault_env full_disk): the run stops with one line
    (the folder, that its disk is full, the resume command), no stack, exit code 1; iteration 0
    is kept (checkpoint, stats) and the run goes on by a resume once there is space."""
    from fault_injection import fault_env
    from mcem_ros.learning.learner import Learner

    out = tmp_path / "run"
    argv = ["-m", "mcem_ros.cli", "run", CONFIG, "--iterations", "2", "--out", str(out), "--bags",
            str(tmp_path / "bags"), "--quiet", *SMALL, *([launch] if launch != "composed" else [])]
    proc = processes.python(*argv, env=fault_env(full_disk="1"))
    text = proc.communicate(timeout=240)[0]
    assert proc.returncode == 1, text
    assert "Traceback" not in text and "FATAL" not in text and "File \"" not in text, text
    said = [ln for ln in text.splitlines() if "is full" in ln]
    assert len(said) == 1, text  # the run's line (then the deploy lines of iteration 0)
    assert said[0].startswith(f"the disk of {out.resolve()} is full (No space left on device"), said[0]
    assert said[0].endswith(f"kept in {out}; after the fix, continue with `mcem run --resume {out}`"), said[0]
    assert Learner.load_checkpoint(out / "checkpoint.npz").iteration == 1
    assert [r["iteration"] for r in json.loads((out / "stats.json").read_text())["iterations"]] == [0]
    resumed = processes.python("-m", "mcem_ros.cli", "run", "--resume", str(out), "--quiet")
    assert resumed.wait(timeout=240) == 0, resumed.stdout.read()
    assert [r["iteration"] for r in json.loads((out / "stats.json").read_text())["iterations"]] == [0, 1]


def test_an_update_uses_only_episodes_that_are_in_the_bag(tmp_path, processes, rclpy_context):
    """kill -9 a node of a worker at a random moment (the worker of the run's k-th step, k random;
    the steps the run needs are fixed by its seed, whichever worker runs them), in 5 runs with two
    workers and one process per node: each run finishes, and every episode an update used (the
    ids in the checkpoint's results) is complete in the bag."""
    import random

    import rclpy
    from mcem_msgs.msg import Step
    from mcem_ros.learning.learner import Learner
    from mcem_ros.nodes.common import QOS_STEPS

    node = rclpy.create_node("kill_moment_probe", context=rclpy_context)
    steps: List[str] = []  #: the worker of each step, in arrival order
    for ns in ("/w0", "/w1"):
        node.create_subscription(Step, f"{ns}/steps", lambda m, n=ns: steps.append(n), QOS_STEPS)
    ex = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
    rng = random.Random(19)
    for run in range(5):
        out = tmp_path / f"run{run}"
        marker = str(out / "params.yaml")
        steps.clear()
        moment, victim = rng.randrange(1, 400), rng.choice(["mcem_ros.nodes.controller", "sim_nodes.mdp2d_sim"])
        proc = processes.python("-m", "mcem_ros.cli", "run", CONFIG, "--processes", "--workers", "2",
                                "--iterations", "2", "--out", str(out), "--bags", str(tmp_path / "bags"),
                                "--quiet", *SMALL, env={"FASTDDS_DEFAULT_PROFILES_FILE": SHORT_LEASE})
        try:
            wait_for(lambda: len(steps) >= moment or proc.poll() is not None, 120,
                     f"{moment} steps of the run", spin)
            pid = _pid_of(marker, victim, f"__ns:={steps[moment - 1]}") if len(steps) >= moment else -1
            assert pid > 0 and proc.poll() is None, "the run ended before a worker could be killed"
            os.kill(pid, signal.SIGKILL)
            wait_for(lambda: proc.poll() is not None, 240, "the run to finish", spin)
            assert proc.returncode == 0, proc.stdout.read()
            used = {i for r in Learner.load_checkpoint(out / "checkpoint.npz").results for i in r.episode_ids}
            recorded = {e.episode_id for e in reconstruct([out / "bag"]).episodes}
            assert len(used) >= 40 and used <= recorded, (run, moment, victim, sorted(used - recorded))
            assert _thetas(out) == batch_thetas(2, n=20)
        finally:
            _kill_all(_run_pids(marker))
    ex.shutdown()
    node.destroy_node()


def test_one_run_folder_is_run_by_one_start_at_a_time(tmp_path, processes):
    """Two `mcem run --out SAME` started together: one runs, the other is refused with one
    line; a run that goes on cannot be resumed a second time meanwhile."""
    for k in range(2):
        out = tmp_path / f"same{k}"
        argv = ["-m", "mcem_ros.cli", "run", CONFIG, "--iterations", "1", "--out", str(out),
                "--no-bag", "--quiet", *SMALL]
        both = [processes.python(*argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                for _ in range(2)]
        for p in both:
            wait_for(lambda: p.poll() is not None, 240, "both starts to end")
        codes = [p.returncode for p in both]
        assert sorted(codes) == [0, 2], codes
        refused = [ln for ln in both[codes.index(2)].stderr.read().splitlines() if ln.strip()]
        assert len(refused) == 1 and ("in use by another `mcem run`" in refused[0]
                                      or "holds a run already" in refused[0]), refused
        from mcem_ros.learning.learner import Learner
        run_id = json.loads((out / "run.json").read_text())["run_id"]
        assert Learner.load_checkpoint(out / "checkpoint.npz").run_id == run_id
        assert len(json.loads((out / "stats.json").read_text())["iterations"]) == 1
    out = tmp_path / "long"
    first = processes.python("-m", "mcem_ros.cli", "run", CONFIG, "--iterations", "100", "--out",
                             str(out), "--no-bag", "--quiet", *SMALL)
    wait_for(lambda: (out / "checkpoint.npz").exists() or first.poll() is not None, 120,
             "the first iteration")
    second = processes.python("-m", "mcem_ros.cli", "run", "--resume", str(out), "--iterations", "200",
                              "--quiet", stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wait_for(lambda: second.poll() is not None, 120, "the second start to be refused")
    assert second.returncode == 2
    assert f"in use by another `mcem run` (pid {first.pid})" in second.stderr.read()
    assert processes.stop(first, signal.SIGINT, timeout=30) == 130
