"""`mcem check-driver` and `mcem run --driver external` agree on every driver variant of
test/own_driver.py: check-driver exits 0 exactly when a short run completes; a run that cannot
work stops within max_unusable episodes (or is refused at the start) with one line naming the
cause, and neither tool prints a traceback. The variants run in parallel threads, each in a
namespace of its own."""
from __future__ import annotations

import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Dict, List, Tuple

import pytest
import yaml

from conftest import wait_for
from helpers import OWN, SHORT_LEASE, mcem

#: name -> (driver arguments, config changes {section: {key: value}}, the run works, a part of
#: the run's last line when it does not)
LOCKSTEP: Dict[str, dict] = {}
REALTIME = {"controller": {"mode": "realtime", "rate_hz": 20.0, "state_timeout": 1.0}}
VARIANTS: Dict[str, Tuple[List[str], dict, bool, str]] = {
    "good": ([], LOCKSTEP, True, ""),
    "ignores_safe": (["--broken", "ignores_safe"], LOCKSTEP, True, ""),
    "no_reason": (["--broken", "no_reason", "--horizon", "8"], LOCKSTEP, True, ""),
    "late_reward": (["--broken", "late_reward"], LOCKSTEP, True, ""),
    "reset_stamp": (["--broken", "reset_stamp"], LOCKSTEP, True, ""),
    "slow_reset": (["--broken", "slow_reset"], LOCKSTEP, True, ""),
    "realtime": (["--realtime", "20"], REALTIME, True, ""),
    "realtime_5hz": (["--realtime", "5"], REALTIME, False, "state reused: "),
    "negative_terminal": (["--broken", "negative_terminal", "--horizon", "8"], LOCKSTEP, False,
                          "rewards must be >= 0"),
    "foreign_run": (["--broken", "foreign_run"], LOCKSTEP, False, "state of another run: "),
    "terminal_reset": (["--broken", "terminal_reset"], LOCKSTEP, False, "terminal at the reset: "),
    "two_drivers": ([], LOCKSTEP, False, "has 2 publishers: "),
    "reward_best_effort": (["--broken", "reward_best_effort"], LOCKSTEP, False,
                           "reliability: the subscription requests reliable, the publisher offers best effort"),
    "nan": (["--broken", "nan"], LOCKSTEP, False, "non-finite state: "),
    "wrong_dim": (["--broken", "wrong_dim"], LOCKSTEP, False, "state has 3 values, expected obs_dim = 2"),
}
#: every variant's config: small episodes, quick stops
BASE = {"learner": {"episodes_per_iteration": 3, "max_horizon": 12, "max_unusable": 4, "reward_timeout": 0.5},
        "controller": {"reset_timeout": 1.0, "state_timeout": 0.5, "reset_backoff_max": 0.2},
        "mcem_run": {"iterations": 2, "driver_timeout": 20.0}}


def _config(tmp_path: Path, name: str, changes: dict) -> Path:
    doc = yaml.safe_load(OWN.read_text())
    for changed in (BASE, changes):
        for section, values in changed.items():
            doc[section]["ros__parameters"].update(values)
    out = tmp_path / f"{name}.yaml"
    out.write_text(yaml.safe_dump(doc))
    return out


def _start(processes, ns: str, args: List[str], node: str = "my_robot_driver", env=None):
    proc = processes.python("test/own_driver.py", "--ns", ns, "--name", node, *args, env=env or {})
    wait_for(lambda: proc.stdout.readline().startswith("driver ready") or proc.poll() is not None, 60,
             "the driver to start")
    assert proc.poll() is None
    return proc


def _both(processes, tmp_path: Path, name: str):
    args, changes, works, cause = VARIANTS[name]
    ns = f"/v_{name}_{uuid.uuid4().hex[:6]}"
    _start(processes, ns, args)
    if name == "two_drivers":
        _start(processes, ns, args, node="second_driver")
    config = _config(tmp_path, name, changes)
    check = mcem("check-driver", str(config), "--ns", ns, "--timeout", "30", timeout=240)
    run = mcem("run", str(config), "--ns", ns, "--out", str(tmp_path / f"run_{name}"), "--no-bag", "--quiet",
                timeout=240)
    return name, check, run


def test_check_driver_exits_0_exactly_when_the_run_completes(processes, tmp_path):
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda n: _both(processes, tmp_path, n), VARIANTS))
    table, wrong = [], []
    for name, check, run in results:
        works, cause = VARIANTS[name][2], VARIANTS[name][3]
        table.append(f"{name:<20} check-driver {check.returncode}  run {run.returncode}")
        last = [ln for ln in run.stderr.splitlines() if " kept in " in ln][-1:] or [""]  # the stop line
        if (check.returncode == 0) != (run.returncode == 0) or (run.returncode == 0) != works:
            wrong.append(f"{name}: check {check.returncode}, run {run.returncode}\n{check.stdout}\n{run.stderr}")
        elif not works and cause not in last[0]:
            wrong.append(f"{name}: the run's last line does not name the cause {cause!r}: {last[0]}")
        for proc in (check, run):
            if "Traceback" in proc.stdout + proc.stderr:
                wrong.append(f"{name}: a traceback\n{proc.stdout}\n{proc.stderr}")
        if check.returncode not in (0, 1):
            wrong.append(f"{name}: check-driver exit {check.returncode}\n{check.stdout}{check.stderr}")
    print("\n".join(table))
    assert not wrong, "\n\n".join(wrong)


@pytest.mark.parametrize("remap", ["{state: /joint_states}", "{command: /rosout}", "{command: policy}"])
def test_a_remap_onto_a_name_of_another_type_is_one_line_in_both_tools(tmp_path, remap):
    config = _config(tmp_path, "remap", {})
    run = mcem("run", str(config), "--out", str(tmp_path / "run"), "--quiet", "--set", f"mcem_run.remap={remap}")
    doc = yaml.safe_load(config.read_text())
    doc["mcem_run"]["ros__parameters"]["remap"] = yaml.safe_load(remap)
    config.write_text(yaml.safe_dump(doc))
    check = mcem("check-driver", str(config), "--timeout", "1")
    for proc in (run, check):
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert len(lines) == 1 and "maps " in lines[0] and "which carries " in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()


def test_a_stop_of_a_config_cause_says_start_a_new_run_and_a_driver_cause_resume():
    from mcem_ros.control.assembly import DropKind, Dropped
    from mcem_ros.control.contract import resume_advice
    from mcem_ros.control.dispatch import no_progress_line
    config = no_progress_line([Dropped("", 1, DropKind.REJECTED, "reward of episode 1 step 8 is -1.0")] * 3)
    assert resume_advice(config, "runs/r").endswith("after a fix of the config, start a new run (the resume "
                                                    "keeps the run's config)")
    driver = no_progress_line([Dropped("", 1, DropKind.ABORTED, "reset failed: no")] * 3)
    assert resume_advice(driver, "runs/r") == "after the fix, continue with `mcem run --resume runs/r`"


def test_a_run_whose_only_driver_dies_mid_episode_stops_with_one_line(processes, tmp_path):
    ns = f"/v_dies_{uuid.uuid4().hex[:6]}"
    # the driver ends without a word (os._exit): with a short lease the run's participant notices
    # it after 2 s, not 20 s
    lease = {"FASTDDS_DEFAULT_PROFILES_FILE": SHORT_LEASE}
    _start(processes, ns, ["--broken", "dies"], env=lease)
    config = _config(tmp_path, "dies", {"mcem_run": {"driver_timeout": 6.0, "iterations": 50},
                                        "learner": {"max_unusable": 0}})  # only the lost worker can stop it
    run = mcem("run", str(config), "--ns", ns, "--out", str(tmp_path / "run"), "--no-bag", "--quiet", timeout=120,
               env=lease)
    stop = [ln for ln in run.stderr.splitlines() if " kept in " in ln]
    assert run.returncode == 1, run.stderr
    assert stop and stop[-1].startswith(f"no worker connected for 16 s (learner.link_timeout): worker {ns} has "
                                        f"no publisher on {ns}/"), run.stderr
    assert "Traceback" not in run.stderr
