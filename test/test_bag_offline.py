"""`mcem offline`: importance-weighted updates from bags only; ESS reported; no silent overwrite."""
from __future__ import annotations

import argparse

import numpy as np
import pytest
import yaml

from mcem_ros.bag.cli import add_commands
from mcem_ros.bag.export import write_episodes
from mcem_ros.bag.offline import (load_theta, offline_updates, settings_from_config, theta_yaml,
                                  write_theta)
from mcem_ros.bag.reconstruct import reconstruct
from mcem_ros.core.episode import Episode, EpisodeBatch
from mcem_ros.learning.mstep import mstep
from mcem_ros.learning.settings import PAPER  # the paper's method, named in full in the configs

U_STAR = 3.0




def bandit(n: int, theta: float, sigma: float, seed: int, first_id: int = 0):
    """One-step bandit: phi = 1, u = theta + eps, r = exp(-(u - 3)^2 / 2)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        eps = rng.normal(scale=sigma, size=(1, 1))
        u = theta + eps
        out.append(Episode(
            episode_id=first_id + i, iteration=0, theta=np.array([theta]), sigma=np.array([sigma]),
            horizon=0, x=np.ones((1, 1)), phi=np.ones((1, 1)), eps=eps, u_raw=u, u_applied=u,
            r=np.exp(-0.5 * (u[:, 0] - U_STAR) ** 2), worker="/"))
    return out


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "bandit.yaml"
    path.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"task": "mdp2d"}},
        "learner": {"ros__parameters": dict(PAPER, features=["0"], algorithm="power", horizon=0,
                                            sigma=[1.0], theta0=[0.0], gamma=0.95)}}))
    return path


def _cli(argv):
    parser = argparse.ArgumentParser(prog="mcem")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_offline_from_other_theta_moves_like_online(config, tmp_path):
    """Episodes under theta_other = 0.5 reused at theta_old = 0: same direction as online."""
    s = settings_from_config(config, obs_dim=1)
    online = bandit(4000, 0.0, 1.0, seed=1)
    d_on = mstep(EpisodeBatch.from_episodes(online), s.theta0, s.schedule, s.policy).theta[0]
    bag = write_episodes(tmp_path / "other", bandit(4000, 0.5, 1.0, seed=2))
    it = offline_updates(reconstruct(bag).episodes, s, iterations=1)[0]
    d_off = it.theta[0] - 0.0
    assert d_on > 0 and d_off > 0  # towards u* = 3
    assert abs(d_off - d_on) < 0.25 * d_on
    assert 0 < it.ess < 4000 and it.w_max > 1 > it.w_min


def test_offline_equals_online_update_bit_for_bit(config, tmp_path):
    """Episodes sampled under theta_old itself: weights are 1 and theta matches the M-step."""
    s = settings_from_config(config, obs_dim=1)
    eps = bandit(300, 0.0, 1.0, seed=3)
    live = mstep(EpisodeBatch.from_episodes(eps), s.theta0, s.schedule, s.policy).theta
    rec = reconstruct(write_episodes(tmp_path / "b", eps))
    it = offline_updates(rec.episodes, s)[0]
    assert it.ess == 300.0 and it.w_min == it.w_max == 1.0
    assert it.theta.tobytes() == live.tobytes()


def test_cli_offline_writes_theta_and_refuses_overwrite(config, tmp_path, capsys):
    bag = write_episodes(tmp_path / "b", bandit(500, 0.5, 1.0, seed=4))
    out = tmp_path / "theta.yaml"
    assert _cli(["offline", str(bag), "--config", str(config), "--iterations", "3",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.count("ESS") == 3 and "weights [" in text
    doc = yaml.safe_load(out.read_text())
    theta = doc["learner"]["ros__parameters"]["theta0"]
    assert "&" not in out.read_text()  # no YAML anchors: rcl's parameter parser rejects them
    assert doc["controller"]["ros__parameters"]["theta"] == theta and theta[0] > 0.5
    assert load_theta(out) == theta
    best = yaml.safe_load((tmp_path / "theta_best.yaml").read_text())  # beside it, theta_best
    assert "theta_best" in text and len(best["controller"]["ros__parameters"]["theta"]) == len(theta)
    before = out.read_text()
    assert _cli(["offline", str(bag), "--config", str(config), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_text() == before
    start = tmp_path / "start.yaml"
    start.write_text(theta_yaml([2.0]))
    assert _cli(["offline", str(bag), "--config", str(config), "--theta", str(start),
                 "--out", str(out), "--force"]) == 0
    assert "ESS" in capsys.readouterr().out and out.read_text() != before


def test_cli_offline_errors(config, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert _cli(["offline", str(tmp_path / "empty"), "--config", str(config),
                 "--out", str(tmp_path / "o.yaml")]) == 2
    assert "no .mcap file" in capsys.readouterr().err
    bag = write_episodes(tmp_path / "b", bandit(5, 0.0, 1.0, seed=5))
    assert _cli(["offline", str(bag), "--config", str(config), "--iterations", "0",
                 "--out", str(tmp_path / "o.yaml")]) == 2
    assert "--iterations" in capsys.readouterr().err
    assert not (tmp_path / "o.yaml").exists()
    with pytest.raises(FileExistsError, match="--force"):
        write_theta(config, [1.0])
    with pytest.raises(ValueError, match="theta"):
        settings_from_config(config, obs_dim=1, theta=[1.0, 2.0])


def test_recorded_run_gives_the_live_update_bit_for_bit(tmp_path):
    """Learner (live) on the 2-D MDP vs `offline` on the bag of the same episodes."""
    from mcem_ros.learning.learner import Learner
    from mcem_ros.learning.rollout import rollout
    from mcem_ros.learning.schedules import GeometricSchedule
    from mcem_ros.learning.tasks import get_task, make_policy

    task = get_task("mdp2d")
    model = task.make_model()
    policy = make_policy(task.blocks, model.obs_dim)
    theta0 = np.array(task.theta0)
    learner = Learner.paper(policy=policy, schedule=GeometricSchedule(0.95, 0.99), theta0=theta0,
                      sigma0=0.5, episodes_per_iteration=30, run_seed=7)
    specs = []
    while (spec := learner.ask()) is not None:
        specs.append(spec)
    episodes = rollout(model, policy, specs)
    for e in episodes:
        learner.tell(e)
    live = learner.update()
    cfg = tmp_path / "mdp2d.yaml"
    cfg.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"task": "mdp2d"}},
        "learner": {"ros__parameters": dict(PAPER, algorithm="mcem", gamma=0.95, delta=0.99,
                                            max_horizon=0, sigma=[0.5],
                                            theta0=theta0.tolist())}}))
    rec = reconstruct(write_episodes(tmp_path / "run", episodes, run_seed=7))
    assert len(rec.episodes) == 30 and rec.skipped == []
    it = offline_updates(rec.episodes, settings_from_config(cfg, obs_dim=2))[0]
    assert live.updated and it.updated
    assert it.theta.tobytes() == live.theta.tobytes()


def test_settings_of_a_gym_config_fit_its_env():
    """`mcem offline --config config/gym_*.yaml` builds the controller of the config's env."""
    from conftest import REPO
    from mcem_ros.bag.offline import settings_from_config
    car = settings_from_config(REPO / "config" / "gym_mountain_car.yaml", 2)
    assert car.policy.n_theta == 3 and car.theta0.tolist() == [0.0] * 3
    assert car.reward_transform.name == "clip"
    pend = settings_from_config(REPO / "config" / "gym_inverted_pendulum.yaml", 4)
    assert pend.policy.n_theta == 5 and pend.sigma.tolist() == [2.0] * 5


def test_offline_keeps_theta_in_the_box_the_controllers_accept(config, tmp_path, capsys):
    """The controller's theta_bounds (or the learner's; they may not differ) bound the offline
    update as they bound the learner's: the theta written is one the controller accepts."""
    cfg = yaml.safe_load(config.read_text())
    cfg["controller"] = {"ros__parameters": {"theta_bounds": [-1.0, 1.0]}}
    boxed = tmp_path / "boxed.yaml"
    boxed.write_text(yaml.safe_dump(cfg))
    bag = write_episodes(tmp_path / "b", bandit(500, 0.5, 1.0, seed=4))
    free = offline_updates(reconstruct(bag).episodes, settings_from_config(config, 1), 3)
    assert free[-1].theta[0] > 1.0 and not any(it.clipped for it in free)  # towards u* = 3
    its = offline_updates(reconstruct(bag).episodes, settings_from_config(boxed, 1), 3)
    assert its[-1].theta[0] == 1.0 and its[-1].clipped
    out = tmp_path / "theta.yaml"
    assert _cli(["offline", str(bag), "--config", str(boxed), "--iterations", "3", "--out", str(out)]) == 0
    assert "clipped to theta_bounds" in capsys.readouterr().out
    assert load_theta(out) == [1.0]
    cfg["learner"]["ros__parameters"]["theta_bounds"] = [-2.0, 2.0]
    boxed.write_text(yaml.safe_dump(cfg))
    assert _cli(["offline", str(bag), "--config", str(boxed), "--out", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.theta_bounds = [-1.0, 1.0] and learner.theta_bounds" in err


@pytest.mark.parametrize("box", [None, [-1.0, 1.0]], ids=["default box", "config box"])
def test_theta_best_of_a_start_outside_the_box_is_written_clipped(config, tmp_path, capsys, box):
    """`--theta [500]` starts outside the box: FILE.yaml and FILE_best.yaml (which may name
    the start itself as the best) both hold thetas inside it, with the default box and with a
    config's tighter one."""
    from mcem_ros.bag.offline import best_path
    cfg = yaml.safe_load(config.read_text())
    if box is not None:
        cfg["controller"] = {"ros__parameters": {"theta_bounds": box}}
    boxed = tmp_path / "boxed.yaml"
    boxed.write_text(yaml.safe_dump(cfg))
    bounds = settings_from_config(boxed, 1).learner.bounds
    bag = write_episodes(tmp_path / "b", bandit(500, 0.5, 1.0, seed=4))
    out = tmp_path / "theta.yaml"
    assert _cli(["offline", str(bag), "--config", str(boxed), "--theta", "[500]", "--out", str(out)]) == 0
    assert "(theta_best clipped to theta_bounds)" in capsys.readouterr().out
    for f in (out, best_path(out)):
        t = load_theta(f)
        assert bounds.low[0] <= t[0] <= bounds.high[0], (f.name, t)


def test_offline_refuses_a_config_of_another_task_than_the_bags_run(config, tmp_path, capsys):
    """A bag names its run's task (metadata.yaml custom_data, from the recorder): a config of
    another task is refused in one line naming both, nothing written; a bag that names none gets
    the config's task, and the summary line says so."""
    eps = bandit(50, 0.0, 1.0, seed=6)
    other = write_episodes(tmp_path / "heli", eps, custom_data={"task": "helicopter"})
    out = tmp_path / "o.yaml"
    assert _cli(["offline", str(other), "--config", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "holds a run of task 'helicopter'" in err and f"--config {config} is of task 'mdp2d'" in err, err
    assert not out.exists()
    same = write_episodes(tmp_path / "mdp", eps, custom_data={"task": "mdp2d"})
    assert _cli(["offline", str(same), "--config", str(config), "--out", str(out)]) == 0
    assert "complete; skipped: none; task 'mdp2d'\n" in capsys.readouterr().out
    unnamed = write_episodes(tmp_path / "old", eps)
    assert _cli(["offline", str(unnamed), "--config", str(config), "--out", str(out), "--force"]) == 0
    assert "task 'mdp2d' of --config (the bags do not name the task of their run)" in capsys.readouterr().out

