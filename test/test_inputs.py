"""Bad inputs, in this process (no DDS): each gives one line on stderr and exit code 2, and
changes no file. The cases of test_cli_errors.py that need no subprocess."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Tuple

import pytest

from conftest import REPO

MDP2D = REPO / "config" / "mdp2d.yaml"


def _tree(root: Path) -> Dict[str, Tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """A working folder with the inputs the cases refer to."""
    from mcem_ros.app import runfolder
    from mcem_ros.core.config import load_config
    d = tmp_path_factory.mktemp("inputs")
    # a run folder whose checkpoint is gone (its stats keep 3 iterations)
    run = d / "nockpt"
    runfolder.write_run(run, {"run_id": "0123456789ab", "task": "mdp2d", "config": str(MDP2D),
                              "cfg": load_config(MDP2D), "sets": [], "iterations": 3, "workers": [""],
                              "bags": str(d / "bags")})
    runfolder.write_stats(run, {}, [{"iteration": k, "theta": [5.0, -1.0], "sigma": [1.0, 1.0]} for k in range(3)])
    (d / "dupkey.yaml").write_text(MDP2D.read_text().replace("    gamma: 0.95", "    gamma: 0.95\n    gamma: 0.9"))
    (d / "dupsection.yaml").write_text(MDP2D.read_text() + "learner:\n  ros__parameters:\n    gamma: 0.9\n")
    (d / "deep.yaml").write_text("learner:\n  ros__parameters:\n    x: " + "[" * 3000 + "]" * 3000 + "\n")
    (d / "folder").mkdir()
    from helpers import synthetic_episodes
    from mcem_ros.bag.export import write_episodes
    write_episodes(d / "bag", synthetic_episodes(3, seed=1), run_id="runa")
    return d


#: (case, argv of `mcem`, text the one line must contain)
RUN = ["run", str(MDP2D), "--out", "new", "--quiet"]
OFFLINE = ["offline", "bag", "--config", str(MDP2D), "--out", "t.yaml"]
CASES: List[Tuple[str, List[str], str]] = [
    ("resume without its checkpoint", ["run", "--resume", "nockpt", "--iterations", "4"],
     "nockpt/checkpoint.npz is missing, but the run has 3 iteration(s) in stats.json"),
    ("features with an underscore", RUN + ["--set", "learner.features=['0_1']"], "features[0] = '0_1'"),
    ("features with a sign", RUN + ["--set", "learner.features=['+0 1']"], "features[0] = '+0 1'"),
    ("sigma all zero, theta0 all zero", RUN + ["--set", "learner.sigma=[0.0]", "--set", "learner.theta0=[0.0, 0.0]"],
     "learner.sigma = [0.0]: all zero explores nothing"),
    ("sigma all zero", RUN + ["--set", "learner.sigma=[0, 0]"], "all zero explores nothing"),
    ("sigma with sigma_relative", RUN + ["--set", "learner.sigma=[1.0]", "--set", "learner.sigma_relative=0.3"],
     "sigma_relative applies only when sigma is empty"),
    ("a key given twice", ["run", "dupkey.yaml", "--out", "new"], "key 'gamma' is given twice"),
    ("a section given twice", ["run", "dupsection.yaml", "--out", "new"], "key 'learner' is given twice"),
    ("a config nested 3000 deep", ["run", "deep.yaml", "--out", "new"], "nested more than 100 levels deep"),
    ("a --set nested 3000 deep", RUN + ["--set", "learner.gamma=" + "[" * 3000 + "]" * 3000],
     "nested more than 100 levels deep"),
    ("a folder as config", ["run", "folder", "--out", "new"], "config folder: is a folder"),
    ("/dev/null as config", ["run", "/dev/null", "--out", "new"], "config /dev/null: is not a regular file"),
    ("offline --theta of booleans", OFFLINE + ["--theta", "[true, false]"],
     "theta must be a list of finite numbers"),
    ("a YAML alias bomb", RUN + ["--set", "learner.theta0=" + "[" + ",".join(["&a0 [x, x]"] + [
        f"&a{k} [*a{k - 1}, *a{k - 1}]" for k in range(1, 18)]) + "]"], "characters left out) ... "),
    ("offline --theta of strings", OFFLINE + ["--theta", "['1', '2']"], "theta must be a list of finite numbers"),
    ("theta_bounds huge", RUN + ["--set", "learner.theta_bounds=[-1e308, 1e308, -1e308, 1e308]"],
     "learner: theta_bounds[0] = [-1e+308, 1e+308]: allowed values in [-1e+150, 1e+150]"),
    ("sigma huge", RUN + ["--set", "learner.sigma=[1e306]"], "go beyond ±1e+150; allowed |theta0_k| and sigma0_k <="),
]
EXPERIMENT = ["experiment", "gym", "--seeds", "1", "--iterations", "1", "--out", "ex", "--quiet", "--set"]
CASES += [
    ("experiment frame_skip -1", EXPERIMENT + ["env_kwargs={frame_skip: -1}"], "env_kwargs.frame_skip = -1: allowed"),
    ("experiment render_mode human", EXPERIMENT + ["env_kwargs={render_mode: human}"], "render_mode = 'human'"),
    ("experiment env of another package", EXPERIMENT + ["env=Ant-v2"], "env 'Ant-v2' with env_kwargs {}: cannot be made"),
    ("experiment env a number", EXPERIMENT + ["env=123"], "env = 123: must be a non-empty string"),
    ("experiment env empty", EXPERIMENT + ["env="], "env = None: must be a non-empty string"),
    ("experiment env a list", EXPERIMENT + ["env=[a]"], "env = ['a']: must be a non-empty string"),
    ("run frame_skip 0", ["run", str(REPO / "config" / "gym_inverted_pendulum.yaml"), "--out", "new", "--set",
                          "gym_sim.env_kwargs={frame_skip: 0}"], "env_kwargs.frame_skip = 0: allowed"),
]
#: (case, environment, argv of `mcem`, text the one line must contain)
ENV_CASES = [
    (f"ROS_SECURITY_ENABLE={v}", {"ROS_SECURITY_ENABLE": v}, RUN, f"ROS_SECURITY_ENABLE='{v}': rcl turns "
     "security on only for exactly 'true'") for v in ("TRUE", "1", "True", "yes")
]


@pytest.mark.parametrize("case,env,argv,expected", [(c, {}, a, e) for c, a, e in CASES] + ENV_CASES,
                         ids=[c[0] for c in CASES + ENV_CASES])
def test_bad_input_is_one_line_and_exit_2(scratch, monkeypatch, capsys, case, env, argv, expected):
    from mcem_ros import cli
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.chdir(scratch)
    monkeypatch.delenv("MCEM_DEBUG", raising=False)
    before = _tree(scratch)
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and len(err) < 1200, err[:2000]
    assert expected in err, err
    assert _tree(scratch) == before, "a file was created or changed"


@pytest.mark.parametrize("text,value", [("1e-3", 0.001), ("1e300", 1e300), ("5e0", 5.0), ("-2E+2", -200.0),
                                        ("1.5e-3", 0.0015), ("3", 3), ("abc1e3", "abc1e3"), ("1e", "1e")])
def test_numbers_as_people_write_them(text, value):
    """YAML 1.1 reads an exponent without a dot as a string; every config, --set, --theta and
    metadata reader takes it as the number it is."""
    from mcem_ros.core.config import read_yaml
    got = read_yaml(f"x: [{text}]")["x"][0]
    assert got == value and type(got) is type(value)


def test_sigma_written_with_an_exponent_is_a_number(tmp_path):
    from mcem_ros.app.run import RunPlan
    from helpers import run_args
    opts = RunPlan.from_args(run_args(tmp_path / "run", set=["learner.sigma=[1e-3]"]))
    learner = next(p for p in opts.nodes if p.name == "learner")
    assert learner.params["sigma"] == [0.001]


@pytest.mark.parametrize("env,kwargs,expected", [
    ("Ant-v2", "", "cannot be made (ImportError"),
    ("GymV26Environment-v0", "", "cannot be made (ImportError"),
    ("phys2d/Pendulum-v0", "", "cannot be made (ModuleNotFoundError"),
    ("InvertedPendulum-v5", "{frame_skip: 0}", "env_kwargs.frame_skip = 0: allowed: an integer >= 1"),
    ("InvertedPendulum-v5", "{frame_skip: -1}", "env_kwargs.frame_skip = -1"),
    ("InvertedPendulum-v5", "{frame_skip: 2.5}", "env_kwargs.frame_skip = 2.5"),
    ("InvertedPendulum-v5", "{reset_noise_scale: abc}", "its reset fails (TypeError"),
    ("InvertedPendulum-v5", "{render_mode: human}", "render_mode = 'human': the stack renders nothing"),
    ("", "", "env = '': expected a gymnasium env id"),
    (123, "", "env = 123: expected a gymnasium env id"),
])
def test_gym_envs_the_stack_cannot_run_are_one_value_error(env, kwargs, expected):
    """What gymnasium or the env's own code would raise (or abort with) is a ValueError naming
    the env and its arguments."""
    from mcem_ros.models.gym import GymEnv
    with pytest.raises(ValueError) as err:
        GymEnv(env, kwargs)
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_env_kwargs_given_as_a_mapping_reach_gym_sim_as_its_yaml_text(tmp_path):
    """`--set gym_sim.env_kwargs={...}` (a mapping, as the help shows) is the string parameter
    gym_sim takes, not a mapping ROS cannot type."""
    from mcem_ros.app.run import RunPlan
    from mcem_ros.models.gym import parse_env_kwargs
    from helpers import run_args
    opts = RunPlan.from_args(run_args(tmp_path / "run", config=str(REPO / "config" / "gym_inverted_pendulum.yaml"),
                                      set=["gym_sim.env_kwargs={reset_noise_scale: 0.05}"]))
    sim = next(p for p in opts.nodes if p.name == "gym_sim")
    assert isinstance(sim.params["env_kwargs"], str)
    assert parse_env_kwargs(sim.params["env_kwargs"]) == {"reset_noise_scale": 0.05}


@pytest.mark.parametrize("default,kind", [
    ("PT.DOUBLE_ARRAY", "a list of numbers"), ("PT.STRING_ARRAY", "a list of strings"), ([0.5], "a list of numbers"),
    (["a"], "a list of strings"), ([1], "a list of integers"), (5, "an integer"), (0.5, "a number"),
    (True, "true or false"), ("x", "a string")])
def test_a_parameter_of_the_wrong_type_says_what_it_takes(default, kind):
    """`theta0: 5` or `sigma: 2.0` on a list parameter declared by type: 'expected a list of
    numbers', not 'expected Type' or 'expected list'."""
    from rclpy.parameter import Parameter
    from mcem_ros.nodes.common import kind_of
    if isinstance(default, str) and default.startswith("PT."):
        default = getattr(Parameter.Type, default[3:])
    assert kind_of(default) == kind


def test_a_mapping_given_with_ros_args_reaches_a_node_as_its_yaml_text():
    """`-p env_kwargs:={reset_noise_scale: 0.05}` (the parameter table's example, as a shell passes
    it): rcl's parser refuses a mapping value; every node's main quotes it first, so that the node
    gets the string parameter it takes."""
    from rclpy.utilities import remove_ros_args

    from mcem_ros.core.config import read_yaml
    from mcem_ros.core.params import quote_mapping_overrides
    from mcem_ros.models.gym import parse_env_kwargs
    argv = ["gym_sim", "--ros-args", "-p", "task:=gym", "-p", "env_kwargs:={reset_noise_scale: 0.05, a: 'b'}",
            "-r", "x:={y}", "--", "-p", "z:={w}"]
    with pytest.raises(RuntimeError, match="parameter override"):
        remove_ros_args(argv)
    quoted = quote_mapping_overrides(argv)
    assert quoted[5] == "env_kwargs:='{reset_noise_scale: 0.05, a: ''b''}'" and quoted[:5] == argv[:5]
    assert quoted[6:] == argv[6:]  # a remap, and what follows `--`, are not parameter overrides
    assert remove_ros_args(quoted[:6]) == ["gym_sim"]
    text = read_yaml(quoted[5].partition(":=")[2])
    assert parse_env_kwargs(text) == {"reset_noise_scale": 0.05, "a": "b"}


@pytest.mark.parametrize("value,expected", [
    ("{frame_skip: 0}", "env_kwargs.frame_skip = 0: allowed: an integer >= 1"),
    ("{frame_skip: [}", "env_kwargs = '{frame_skip: [}': expected a YAML mapping"),
])
def test_gym_sim_takes_env_kwargs_as_a_mapping_after_ros_args(processes, value, expected):
    """The node itself, started with the mapping: its own check of the value answers (one line,
    exit code 2), not rcl's parser with a traceback."""
    proc = processes.python("-m", "sim_nodes.gym_sim", "--ros-args", "-p", "task:=gym", "-p", f"env_kwargs:={value}")
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 2, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in out and expected in lines[0], out


def test_offline_from_a_huge_theta_gives_no_numpy_warnings(scratch, monkeypatch, capsys):
    """`--theta 1e308`: the weights overflow; no numpy warning lines, what is written is finite."""
    import warnings

    from mcem_ros import cli
    monkeypatch.chdir(scratch)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        code = cli.main(["offline", "bag", "--config", str(MDP2D), "--theta", "[1e308, 1e308]", "--out",
                         str(scratch.parent / "huge.yaml")])
    err = capsys.readouterr().err
    assert code in (0, 2) and "Traceback" not in err and len(err.strip().splitlines()) <= 1, err
    assert [str(w.message) for w in seen if issubclass(w.category, RuntimeWarning)] == []


def test_security_policy_takes_the_workers_of_mcem_run(tmp_path):
    """`mcem security policy --workers` takes what `mcem run --workers` takes: a count, or the
    robots' namespaces."""
    from mcem_ros import cli
    from mcem_ros.app.security import read_policy
    for workers, ns in (("2", {"/w0", "/w1"}), ("/robot1,/robot2", {"/robot1", "/robot2"})):
        out = tmp_path / f"policy{len(workers)}.xml"
        assert cli.main(["security", "policy", str(MDP2D), "--workers", workers, "--out", str(out)]) == 0
        assert {p.namespace for p in read_policy(out.read_text()) if p.node == "controller"} == ns
