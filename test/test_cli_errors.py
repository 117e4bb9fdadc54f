"""Every bad input of `mcem` and of the nodes: one line on stderr, exit code 2, no traceback, and
no file created or changed."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Tuple

import pytest

from conftest import REPO

MDP2D = REPO / "config" / "mdp2d.yaml"


def _tree(root: Path) -> Dict[str, Tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in root.rglob("*")}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """A working folder with the bad inputs the table refers to."""
    d = tmp_path_factory.mktemp("cli")
    (d / "empty.yaml").write_text("")
    (d / "broken.yaml").write_text("learner:\n  ros__parameters:\n    gamma: [0.9\n")
    text = MDP2D.read_text()
    (d / "typo.yaml").write_text(text.replace("episodes_per_iteration: 50",
                                              "episodes_per_iteraton: 5"))
    (d / "section.yaml").write_text(text.replace("\nlearner:", "\nlerner:"))
    (d / "runkey.yaml").write_text(text.replace("    iterations: 15", "    iteratons: 15"))
    (d / "afile").write_text("not a folder\n")
    (d / "bad_theta.yaml").write_text("learner: {ros__parameters: {theta0: [1, 2\n")
    (d / "theta_map.yaml").write_text(text.replace("theta0: [5.0, -1.0]", "theta0: {a: 1}"))
    (d / "iterations_x.yaml").write_text(text.replace("    iterations: 15", "    iterations: 'x'"))
    (d / "binary.yaml").write_bytes(text.encode()[:200] + b"\xff\xfe\x00\x9c binary")
    (d / "other_sim.yaml").write_text(text + "robba_sim:\n  ros__parameters:\n    mode: lockstep\n")
    (d / "owned.yaml").write_text(text.replace("    run_seed: 1", "    run_seed: 1\n    iterations: 3"))
    from helpers import synthetic_episodes
    from mcem_ros.bag.export import records_for
    from mcem_ros.bag.writer import BagWriter
    with BagWriter(d / "mixed") as w:
        for rid, seed, t0 in (("runa", 1, 10**18), ("runb", 2, 2 * 10**18)):
            for topic, msgtype, data, stamp in records_for(synthetic_episodes(3, seed=seed),
                                                           run_id=rid, start_ns=t0):
                w.write(topic, msgtype, data, stamp)
    _unsafe_bags(d)
    _bad_metadata(d)
    import json
    from mcem_ros.core.config import load_config
    (d / "badworkers").mkdir()  # a run folder whose run.json names its workers with a string
    (d / "badworkers" / "run.json").write_text(json.dumps({
        "run_id": "0123456789ab", "task": "mdp2d", "config": str(MDP2D), "cfg": load_config(MDP2D),
        "sets": [], "iterations": 3, "workers": "abc", "bags": "bags"}))
    (d / "badid").mkdir()  # a run folder whose run.json names a run id that is a path
    (d / "badid" / "run.json").write_text(json.dumps({
        "run_id": "../../etc/x; rm -rf /", "task": "mdp2d", "config": str(MDP2D),
        "cfg": load_config(MDP2D), "sets": [], "iterations": 3, "workers": [""], "bags": "bags"}))
    return d


def _bad_metadata(d: Path) -> None:
    """Bag folders whose metadata.yaml is a list, has a string for its information, a number
    for its file list, or is not text."""
    import shutil
    import yaml
    meta = yaml.safe_load((d / "mixed" / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = 5
    for name, text in (("meta_list", b"- 1\n- 2\n"),
                       ("meta_info", b"rosbag2_bagfile_information: hello\n"),
                       ("meta_paths", yaml.safe_dump(meta).encode()),
                       ("meta_binary", b"\xff\xfe\x00\x01 binary")):
        shutil.copytree(d / "mixed", d / name)
        (d / name / "metadata.yaml").write_bytes(text)


def _unsafe_bags(d: Path) -> None:
    """Bag folders whose files are not regular files inside them (next to a good bag)."""
    import shutil
    import yaml
    good = d / "mixed"
    shutil.copy(good / "mixed.mcap", d / "outside.mcap")
    meta = yaml.safe_load((good / "metadata.yaml").read_text())
    for name, listed in (("dotdot", "../outside.mcap"), ("absolute", str(d / "outside.mcap"))):
        (d / name).mkdir()
        meta["rosbag2_bagfile_information"]["relative_file_paths"] = [listed]
        (d / name / "metadata.yaml").write_text(yaml.safe_dump(meta))
    (d / "link").mkdir()
    (d / "link" / "link.mcap").symlink_to(d / "outside.mcap")
    (d / "fifo").mkdir()
    os.mkfifo(d / "fifo" / "fifo.mcap")
    (d / "metalink").mkdir()
    (d / "metalink" / "metadata.yaml").symlink_to(good / "metadata.yaml")
    (d / "metalink" / "metalink.mcap").symlink_to("../outside.mcap")


RUN = ["-m", "mcem_ros.cli", "run"]
EXPERIMENT = ["-m", "mcem_ros.cli", "experiment", "mdp2d", "--seeds", "1", "--iterations", "1"]
BAG_INFO = ["-m", "mcem_ros.cli", "bag", "info"]
#: (case, argv after the interpreter, text the one line must contain)
CASES: List[Tuple[str, List[str], str]] = [
    # 1: runs kept apart
    ("offline of a bag holding two runs", ["-m", "mcem_ros.cli", "offline", "mixed", "--config",
                                           str(MDP2D), "--out", "t.yaml"], "2 learning runs"),
    ("offline of a run not in the bag", ["-m", "mcem_ros.cli", "offline", "mixed", "--config",
                                         str(MDP2D), "--run", "nope", "--out", "t.yaml"],
     "run 'nope' is not in the bags"),
    # 5: typos
    ("unknown learner key", RUN + ["typo.yaml", "--iterations", "1"],
     "unknown parameter 'episodes_per_iteraton'; did you mean 'episodes_per_iteration'?"),
    ("unknown section", RUN + ["section.yaml"], "unknown section 'lerner'; did you mean 'learner'?"),
    ("unknown mcem_run key", RUN + ["runkey.yaml"], "unknown key 'iteratons'; did you mean 'iterations'?"),
    ("empty config", RUN + ["empty.yaml"], "the file is empty"),
    ("unknown --set node", RUN + [str(MDP2D), "--set", "lerner.gamma=0.9"], "did you mean 'learner'?"),
    ("unknown node parameter via --set", RUN + [str(MDP2D), "--set", "controller.rate=5"],
     "controller: unknown parameter 'rate'"),
    # 6: no tracebacks
    ("parameter out of range", RUN + [str(MDP2D), "--set", "learner.gamma=2.0"],
     "parameter 'gamma'"),
    ("node parameter out of range", RUN + [str(MDP2D), "--set", "controller.state_timeout=-1.0"],
     "parameter 'state_timeout'"),
    ("node parameter out of range, processes",
     RUN + [str(MDP2D), "--processes", "--set", "controller.state_timeout=-1.0"],
     "parameter 'state_timeout'"),
    ("YAML syntax error", RUN + ["broken.yaml"], "not valid YAML"),
    ("theta0 of the wrong length", RUN + [str(MDP2D), "--set", "learner.theta0=[1.0, 2.0, 3.0]"],
     "learner.theta0: expected 2 finite values"),
    ("features index out of range", RUN + [str(MDP2D), "--set", "learner.features=['0 5']"],
     "observation index 5"),
    ("--out is a file", RUN + [str(MDP2D), "--out", "afile"], "--out afile is a file"),
    ("extra node that does not exist", RUN + [str(MDP2D), "--set", "mcem_run.extra_nodes=[bogus]"],
     "'extra_nodes' entry 'bogus' is not a node"),
    ("resume of a folder that is no run", RUN + ["--resume", "afile"], "not a run folder"),
    ("experiment --out is a file", ["-m", "mcem_ros.cli", "experiment", "mdp2d", "--seeds", "1",
                                    "--iterations", "1", "--out", "afile"], "afile"),
    ("offline --theta with bad YAML", ["-m", "mcem_ros.cli", "offline", "mixed", "--config",
                                       str(MDP2D), "--run", "runa", "--theta", "bad_theta.yaml",
                                       "--out", "t.yaml"], "not valid YAML"),
    ("offline --theta neither file nor list", ["-m", "mcem_ros.cli", "offline", "mixed", "--config",
                                               str(MDP2D), "--run", "runa", "--theta", "nofile",
                                               "--out", "t.yaml"], "no such file"),
    # theta_bounds: one value for the learner and the controllers
    ("theta_bounds of the wrong length", RUN + [str(MDP2D), "--set", "controller.theta_bounds=[0, 1]"],
     "controller: theta_bounds has 2 values: allowed 4 ([lo, hi] for each of the 2 parameters"),
    ("theta0 outside theta_bounds", RUN + [str(MDP2D), "--set", "controller.theta_bounds=[0, 1, -2, 0]"],
     "controller: theta0[0] = 5 is outside theta_bounds[0] = [0, 1]"),
    ("theta_bounds of learner and controller differ",
     RUN + [str(MDP2D), "--set", "controller.theta_bounds=[0, 10, -2, 0]", "--set",
            "learner.theta_bounds=[0, 11, -2, 0]"], "controller.theta_bounds = [0, 10, -2, 0] and "
                                                   "learner.theta_bounds = [0, 11, -2, 0] differ"),
    ("max_theta_step with CMA-ES", RUN + [str(MDP2D), "--algorithm", "cma", "--set",
                                          "controller.max_theta_step=[1.0]"], "not with algorithm cma"),
    ("standalone controller deploying a theta outside its bounds",
     ["-m", "mcem_ros.nodes.controller", "--ros-args", "-p", "deploy:=true", "-p", "theta:=[500.0, -1.0]"],
     "theta = [500.0, -1.0] (deploy): theta[0] = 500 is outside theta_bounds[0] = [-45, 55]"),
    # only regular files inside a bag folder are read (and nothing hangs)
    ("metadata.yaml lists ../", BAG_INFO + ["dotdot"], "'../outside.mcap' is not a file name inside the bag folder"),
    ("metadata.yaml lists an absolute path", ["-m", "mcem_ros.cli", "offline", "absolute",
                                              "--config", str(MDP2D), "--out", "t.yaml"],
     "outside.mcap' is not a file name inside the bag folder"),
    ("a .mcap link out of the bag", BAG_INFO + ["link"], "outside the bag folder"),
    ("metadata.yaml links out of the bag", BAG_INFO + ["metalink"], "outside the bag folder"),
    ("a FIFO named .mcap in a bag", BAG_INFO + ["fifo"], "'fifo.mcap' is a FIFO"),
    ("a FIFO named .mcap, offline", ["-m", "mcem_ros.cli", "offline", "fifo", "--config",
                                     str(MDP2D), "--out", "t.yaml"], "is a FIFO"),
    ("a FIFO given as the bag file", BAG_INFO + ["fifo/fifo.mcap"], "fifo.mcap is a FIFO"),
    # 3: checked before anything is created
    ("evaluation gamma is NaN", RUN + [str(MDP2D), "--set", "mcem_run.evaluation={gamma: .nan}"],
     "mcem_run.evaluation.gamma must be a finite number in [0.0, 1.0]"),
    ("evaluation runs < 0", RUN + [str(MDP2D), "--set", "mcem_run.evaluation={runs: -1}"],
     "mcem_run.evaluation.runs must be an integer >= 0"),
    ("waiting for a recorder that does not run", RUN + [str(MDP2D), "--no-bag", "--set",
                                                        "learner.wait_recorded=true"],
     "learner.wait_recorded = true needs the recorder"),
    # 6: never a non-finite theta in a file
    ("offline --theta with NaN", ["-m", "mcem_ros.cli", "offline", "mixed", "--config", str(MDP2D),
                                  "--run", "runa", "--theta", "[.nan, 2]", "--out", "t.yaml"],
     "theta must be finite numbers"),
    ("controller theta with inf", RUN + [str(MDP2D), "--processes", "--set", "controller.theta=[.inf, 1.0]"],
     "controller.theta = [inf, 1.0]: theta must be finite numbers"),
    # 8: run ids are checked where they enter
    ("run.json whose run id is a path", RUN + ["--resume", "badid"],
     "run.json run_id = '../../etc/x; rm -rf /': allowed"),
    ("--run that is not a run id", BAG_INFO + ["mixed", "--run", "../x"], "--run = '../x': allowed"),
    ("--run of offline that is not a run id", ["-m", "mcem_ros.cli", "offline", "mixed", "--config",
                                               str(MDP2D), "--run", "a b", "--out", "t.yaml"],
     "--run = 'a b': allowed"),
    # tracebacks for user mistakes, messages that name the field or file
    ("theta0 a mapping via --set", RUN + [str(MDP2D), "--set", "learner.theta0={a: 1}"],
     "learner.theta0: expected 2 finite values (one per feature of ['0 1']), got {'a': 1}"),
    ("theta0 a mapping in the config", RUN + ["theta_map.yaml"], "learner.theta0: expected 2 finite values"),
    ("theta0 a string", RUN + [str(MDP2D), "--set", "learner.theta0=abc"],
     "learner.theta0: expected 2 finite values (one per feature of ['0 1']), got 'abc'"),
    ("theta0 too large for the default box", RUN + [str(MDP2D), "--set", "learner.theta0=[1e308, 1e308]"],
     "theta0 = [1e+308, 1e+308]: the default theta_bounds (theta0 ± 10 max(|theta0|, sigma0)) go "
     "beyond ±1e+150; allowed |theta0_k| and sigma0_k <= 9.09e+148, or set theta_bounds"),
    ("mcem_run.iterations a string", RUN + ["iterations_x.yaml"],
     "section 'mcem_run': 'iterations' must be an integer >= 1, got x"),
    ("mcem_run.iterations a string via --set", RUN + [str(MDP2D), "--set", "mcem_run.iterations=x"],
     "'iterations' must be an integer >= 1, got x"),
    ("a binary config", RUN + ["binary.yaml"], "config binary.yaml: not a text file (UTF-8 YAML expected"),
    ("metadata.yaml a list", BAG_INFO + ["meta_list"], "meta_list/metadata.yaml: expected a mapping"),
    ("metadata.yaml information a string", BAG_INFO + ["meta_info"], "meta_info/metadata.yaml: expected a mapping"),
    ("metadata.yaml relative_file_paths a number", BAG_INFO + ["meta_paths"],
     "bag meta_paths: metadata.yaml 'relative_file_paths' must be a list of file names, got 5"),
    ("a binary metadata.yaml", BAG_INFO + ["meta_binary"], "meta_binary/metadata.yaml: not a readable YAML file"),
    *[(f"experiment --set {kv}", EXPERIMENT + ["--set", kv], f"--set '{kv}': {expect}") for kv, expect in (
        ("eval_runs=[1,2]", "eval_runs = [1, 2]: must be a number in [1, inf]"),
        ("theta1_range=null", "theta1_range = None: must be a list of finite numbers"),
        ("delta=abc", "delta = 'abc': must be a number in (0.0, 1.0)"),
        ("theta1_range=[5]", "theta1_range = [5]: must be [lo, hi] with lo < hi, e.g. [0.0, 60.0]"),
        ("power_horizons=hello", "power_horizons = 'hello': must be a list of finite numbers"),
        ("power_horizons=[20, 0.5]", "power_horizons = [20, 0.5]: must be a list of integers >= 1"),
        ("goal_terminates=maybe", "goal_terminates = 'maybe': must be true or false"),
        ("eval_horizn=30", "unknown setting of experiment mdp2d; did you mean 'eval_horizon'?"),
        ("learner=5", "learner = 5: must be a mapping of learner settings"),
        ("learner={sigma_adaption: none}", "learner: unknown setting 'sigma_adaption'; did you mean "
                                           "'sigma_adaptation'?"),
        # every run of a sweep would share one seed: refused
        ("learner={run_seed: 3}", "learner.run_seed: the sweep seeds each run itself"))],
    # accepted or ignored silently before: refused
    *[(f"--set {kv}, which mcem run sets itself", RUN + [str(MDP2D), "--set", kv], expect) for kv, expect in (
        ("learner.run_id=abc", "`mcem run` sets learner.run_id itself (each run has its own)"),
        ("learner.checkpoint=c.npz", "`mcem run` sets learner.checkpoint itself (OUT/checkpoint.npz: use --out)"),
        ("learner.iterations=3", "`mcem run` sets learner.iterations itself (use --iterations)"),
        ("controller.task=robba", "`mcem run` gives every node the run's task ('mdp2d')"),
        ("recorder.bag_dir=b", "`mcem run` sets recorder.bag_dir itself (use --bags)"))],
    ("a config key mcem run sets itself", RUN + ["owned.yaml"],
     "owned.yaml: learner.iterations = 3: `mcem run` sets learner.iterations itself (use --iterations)"),
    ("--set for a node the run does not start", RUN + [str(MDP2D), "--set", "robba_sim.mode=lockstep"],
     "this run does not start robba_sim (it starts learner, mdp2d_sim, controller, recorder)"),
    ("--set for the recorder with --no-bag", RUN + [str(MDP2D), "--no-bag", "--set", "recorder.chunk_kib=64"],
     "this run does not start recorder"),
    ("--set for the reward node without reward_node", RUN + [str(MDP2D), "--set", "reward.gamma=0.9"],
     "this run does not start reward"),
    ("a config section for a node the run cannot start", RUN + ["other_sim.yaml"],
     "section 'robba_sim' is for a node this run does not start"),
    ("model_params naming no simulator parameter", RUN + [str(MDP2D), "--set", "mcem_run.model_params=[nonexistent]"],
     "mcem_run.model_params entry 'nonexistent' is not a parameter of the model of task 'mdp2d' "
     "(allowed: goal_terminates, sigma_kappa"),
    ("model_params naming a simulator parameter the model does not take",
     RUN + [str(MDP2D), "--set", "mcem_run.model_params=[mode]"],
     "mcem_run.model_params = ['mode']: the model of task 'mdp2d' does not take them"),
    ("model_params not a list of names", RUN + [str(MDP2D), "--set", "mcem_run.model_params=5"],
     "'model_params' must be a list of the simulator's parameter names, got 5"),
    ("extra_nodes naming the learner", RUN + [str(MDP2D), "--set", "mcem_run.extra_nodes=[learner]"],
     "'extra_nodes' entry 'learner': `mcem run` starts it itself (allowed: tilt_estimator)"),
    ("run.json workers a string", RUN + ["--resume", "badworkers"],
     "run.json workers = 'abc': expected a list of 1..64 namespaces"),
    # 7: smaller traps
    ("standalone sim with a negative noise", ["-m", "sim_nodes.mdp2d_sim", "--ros-args", "-p",
                                              "sigma_kappa:=-1.0"], "parameter 'sigma_kappa'"),
    ("standalone learner with a typo", ["-m", "mcem_ros.nodes.learner", "--ros-args", "-p",
                                        "episodes_per_iteraton:=5"],
     "did you mean 'episodes_per_iteration'?"),
]


@pytest.mark.parametrize("case,argv,expect", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_exit_2(scratch, case, argv, expect):
    before = _tree(scratch)
    env = dict(os.environ, PYTHONUNBUFFERED="1", MCEM_DEBUG="")
    proc = subprocess.run([sys.executable, *argv], cwd=scratch, env=env, capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert expect in lines[0], lines[0]
    assert _tree(scratch) == before, "files were created or changed"


def test_a_device_named_mcap_is_not_read(tmp_path):
    bag = tmp_path / "dev"
    bag.mkdir()
    try:
        os.mknod(bag / "dev.mcap", 0o666 | stat.S_IFCHR, os.makedev(1, 5))  # /dev/zero
    except PermissionError:
        pytest.skip("creating a device node needs CAP_MKNOD")
    proc = subprocess.run([sys.executable, *BAG_INFO, str(bag)], capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2 and "'dev.mcap' is a device" in proc.stderr, proc.stderr
    assert len(proc.stderr.splitlines()) == 1


def test_integers_where_floats_are_declared_and_inline_theta_lists_are_taken(scratch, tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    out = tmp_path / "run"
    run = subprocess.run([sys.executable, *RUN, str(MDP2D), "--iterations", "1", "--out", str(out),
                          "--no-bag", "--quiet", "--set", "controller.state_timeout=2",
                          "--set", "learner.episodes_per_iteration=5",
                          "--set", "mcem_run.evaluation={runs: 0}"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr
    off = subprocess.run([sys.executable, "-m", "mcem_ros.cli", "offline", str(scratch / "mixed"),
                          "--config", str(MDP2D), "--run", "runa", "--theta", "[1, 2]", "--out",
                          str(tmp_path / "t.yaml")], env=env, capture_output=True, text=True,
                         timeout=120)
    assert off.returncode == 0, off.stderr
    assert (tmp_path / "t.yaml").exists()


@pytest.mark.parametrize("where", ["mcem_ros.cli._parser", "mcem_ros.app.run.check_writable"])
def test_ctrl_c_during_start_up_is_one_line_and_130(tmp_path, monkeypatch, capsys, where):
    """Ctrl-C before `mcem run` installs its signal handler (while the arguments are parsed, or
    the config is checked): one line, exit code 130, no traceback, nothing created."""
    import importlib
    from mcem_ros import cli

    def interrupt(*_a, **_k):
        raise KeyboardInterrupt
    module, name = where.rsplit(".", 1)
    monkeypatch.setattr(importlib.import_module(module), name, interrupt)
    monkeypatch.delenv("MCEM_DEBUG", raising=False)
    monkeypatch.chdir(tmp_path)
    code = cli.main(["run", str(MDP2D), "--out", "run", "--quiet", "--set", "mcem_run.evaluation={runs: 0}"])
    err = capsys.readouterr().err
    assert code == 130, err
    assert err.splitlines() == [f"{'mcem' if 'cli' in module else 'mcem run'}: interrupted (Ctrl-C)"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where", ["mcem_ros.cli._parser", "mcem_ros.app.run.check_writable"])
def test_sigterm_during_start_up_is_one_line_and_143(tmp_path, where):
    """SIGTERM before `mcem run` installs its signal handler: the same kind of line as Ctrl-C,
    exit code 143, no traceback, nothing created (a process of its own: without the handler the
    signal ends it at once)."""
    module, name = where.rsplit(".", 1)
    code = (f"import importlib, os, signal, sys\n"
            f"def term(*_a, **_k):\n    os.kill(os.getpid(), signal.SIGTERM)\n"
            f"setattr(importlib.import_module({module!r}), {name!r}, term)\n"
            f"from mcem_ros import cli\n"
            f"sys.exit(cli.main(['run', {str(MDP2D)!r}, '--out', 'run', '--quiet', '--set', "
            f"'mcem_run.evaluation={{runs: 0}}']))\n")
    env = {k: v for k, v in os.environ.items() if k != "MCEM_DEBUG"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 143, (proc.returncode, proc.stderr)
    want = "mcem" if "cli" in module else "mcem run"
    assert proc.stderr.splitlines() == [f"{want}: interrupted (SIGTERM)"], proc.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("config,sets,driver", [
    ("robba.yaml", [], None),  # its tilt_estimator section: the node is an option of the task
    ("robba.yaml", ["mcem_run.extra_nodes=[tilt_estimator]", "tilt_estimator.dt=0.02",
                    "robba_sim.publish_state=false"], None),
    ("mdp2d.yaml", ["mcem_run.reward_node=true", "reward.state_qos=reliable"], None),
    ("mdp2d.yaml", ["learner.theta0=[]"], "external"),  # its sim section feeds the model
    ("gym_inverted_pendulum.yaml", ["gym_sim.max_steps=500"], None),
    ("robot_template.yaml", [], "external"),
])
def test_the_sections_and_sets_a_run_uses_are_taken(tmp_path, config, sets, driver):
    """What the refusals above must not refuse: the shipped configs' sections, a --set of an
    extra node, of the reward node when it runs, of the task's simulator; an empty theta0 (the
    task's)."""
    from mcem_ros.app.run import RunPlan
    from helpers import run_args
    opts = RunPlan.from_args(run_args(tmp_path / "run", config=str(REPO / "config" / config), set=sets,
                                      driver=driver, ns=None, live=None))
    names = {n.name for n in opts.nodes}
    assert {s.partition(".")[0] for s in sets} - {"mcem_run"} <= names
    assert all("theta0" not in n.params or n.params["theta0"] for n in opts.nodes)


@pytest.mark.parametrize("run_id", ["95201016e33", "123456789012"])
def test_numeric_looking_strings_stay_strings_in_the_parameter_file(tmp_path, processes, run_id):
    """A run id such as 95201016e33 or 123456789012 (12 random hex digits can look like a
    number) reaches the node as a string, not as the number ROS 2's parameter-file parser
    would make of it."""
    from types import SimpleNamespace

    from mcem_ros.app.launch import params_file
    f = params_file([SimpleNamespace(name="recorder", namespace="", params={
        "run_id": run_id, "bag_dir": str(tmp_path / "bag"), "compression": "bogus"})],
        tmp_path / "params.yaml")
    proc = processes.python("-m", "mcem_ros.nodes.recorder", "--ros-args", "--params-file", str(f))
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 2, out
    assert "compression" in out and "run_id" not in out, out  # run_id was taken as the string it is


def _on_read_only(folder: Path, argv: List[str]) -> List[str]:
    """``argv`` (after the interpreter) run so that ``folder`` is on a read-only file system:
    a read-only tmpfs mounted in a mount namespace of its own (root), or mode 555 (others)."""
    import shutil
    if os.geteuid() != 0:
        folder.chmod(0o555)
        return [sys.executable, *argv]
    if shutil.which("unshare") is None:
        pytest.skip("needs unshare(1) to mount a read-only file system")
    return ["unshare", "-rm", "sh", "-c", 'mount -t tmpfs -o ro tmpfs "$0" && exec "$@"', str(folder),
            sys.executable, *argv]


def _digests(root: Path) -> Dict[str, str]:
    import hashlib
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file()
            else "folder" for p in sorted(root.rglob("*"))}


def test_a_failed_start_leaves_nothing_and_a_failed_resume_leaves_the_run_as_it_was(tmp_path):
    import json
    from mcem_ros.app.run import RunPlan, run_stack
    from helpers import run_args

    env = dict(os.environ, PYTHONUNBUFFERED="1", MCEM_DEBUG="")

    def mcem(argv: List[str]) -> str:
        proc = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=240, stdin=subprocess.DEVNULL)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, proc.stderr)
        assert "Traceback" not in proc.stderr + proc.stdout
        return lines[0]

    ro = tmp_path / "ro"
    ro.mkdir()
    line = mcem(_on_read_only(ro, RUN + [str(MDP2D), "--out", "new", "--bags", str(ro / "bags")]))
    assert f"--bags {ro / 'bags'}" in line and "not writable" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ro"]  # no run folder

    out = tmp_path / "run"
    assert run_stack(RunPlan.from_args(run_args(out, iterations=1, no_bag=False, set=[
        "learner.episodes_per_iteration=5", "mcem_run.evaluation={runs: 0}"]))) == 0
    doc = json.loads((out / "run.json").read_text())
    line = mcem(_on_read_only(ro, RUN + ["--resume", str(out), "--iterations", "2", "--bags",
                                         str(ro / "bags")]))
    assert "not writable" in line, line
    # the run's own settings no longer fit its checkpoint: the learner refuses to start
    doc["cfg"]["learner"]["algorithm"] = "cma"
    (out / "run.json").write_text(json.dumps(doc))
    before = (_digests(out), _digests(tmp_path / "bags"))
    line = mcem([sys.executable, *RUN, "--resume", str(out), "--iterations", "2", "--processes"])
    assert "algorithm" in line, line
    assert (_digests(out), _digests(tmp_path / "bags")) == before  # run.json, logs, segments
