"""Batch execution of episodes on a BatchModel, in exactly the step order of one episode.

Each spec gets its own streams from ``episode_streams(run_seed, episode_id)``, so an episode is
bit-identical whether it runs alone, in a batch here, or on the ROS controller and simulator.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from mcem_ros.core.checks import check_int
from mcem_ros.core.episode import Episode, EpisodeSpec, Told, discount_weights
from mcem_ros.core.seeding import episode_streams
from mcem_ros.learning.learner import IterationResult, Learner
from mcem_ros.learning.policy import LinearGaussianPolicy, saturation
from mcem_ros.models.base import BatchModel, state_reward

#: per-step reward functions of an observation batch (N, obs_dim) -> (N,); None = the model's own
#: reward of each state (:func:`mcem_ros.models.base.state_reward`, which also reads the reward
#: a gymnasium env gave the transition into it)
RewardFns = dict[str, Callable[[np.ndarray], np.ndarray] | None]


def rollout(model: BatchModel, policy: LinearGaussianPolicy, specs: Sequence[EpisodeSpec],
            worker: str = "batch") -> list[Episode]:
    """Run every spec for t = 0..horizon (or until terminal) and return the episodes in order."""
    specs = list(specs)
    if not specs:
        return []
    if policy.obs_dim != model.obs_dim or policy.action_dim != model.action_dim:
        raise ValueError(
            f"rollout: policy (obs_dim={policy.obs_dim}, action_dim={policy.action_dim}) does not fit "
            f"model {model.name} (obs_dim={model.obs_dim}, action_dim={model.action_dim})"
        )
    N, n = len(specs), policy.n_theta
    for sp in specs:
        if sp.horizon < 0:
            raise ValueError(f"rollout: episode {sp.episode_id} horizon must be >= 0, got {sp.horizon}")
    theta = np.stack([np.asarray(s.theta, dtype=float) for s in specs])
    sigma = np.stack([np.asarray(s.sigma, dtype=float) for s in specs])
    T = np.array([int(s.horizon) for s in specs])
    Lmax = int(T.max()) + 1
    # Each episode's eps_0..eps_T and its reset and process noise w_0..w_{T-1}, drawn up front in
    # one block per stream: the same values as one draw per step (a stream is consumed in order,
    # and nothing else draws from it), so the loop below costs the same whatever N is.
    EPS = np.zeros((N, Lmax, n))
    W = np.zeros((N, max(Lmax - 1, 1), model.noise_dim))
    w0 = np.zeros((N, model.reset_noise_dim))
    for i, sp in enumerate(specs):
        st = episode_streams(sp.run_seed, sp.episode_id)
        L = int(sp.horizon) + 1
        EPS[i, :L] = policy.episode_exploration(sp.run_seed, sp.episode_id, sp.sigma, sp.exploration,
                                                sp.factor).block(L)
        w0[i] = st.dynamics.standard_normal(model.reset_noise_dim)
        W[i, :L - 1] = st.dynamics.standard_normal((L - 1, model.noise_dim))
    ended_terminal = np.zeros(N, dtype=bool)
    saturate = saturation(model.u_low, model.u_high)
    # The loop works on the rows still running (compacted only when some end); each step's
    # arrays are kept as they are and put in episode order once, at the end.
    s = model.reset(w0)
    active, th, Ta = np.arange(N), theta, T
    term = np.zeros(N, dtype=bool)
    rows: list[np.ndarray] = []
    cols: tuple[list[np.ndarray], ...] = ([], [], [], [], [])  # x, phi, u_raw, u_applied, r
    t = 0
    while True:
        x = model.observe(s)
        r = state_reward(model, s, x)
        phi = policy.features(x)
        u_raw = policy.action(th, EPS[active, t], phi)
        u = saturate(u_raw)
        rows.append(active)
        for col, v in zip(cols, (x, phi, u_raw, u, r)):
            col.append(v)
        done = term | (Ta == t)
        if done.any():
            ended_terminal[active[done]] = term[done]
            keep = ~done
            active, th, Ta, s, u = active[keep], th[keep], Ta[keep], s[keep], u[keep]
            if not active.size:
                break
        s, term_new = model.step(s, u, W[active, t])
        term = np.asarray(term_new, dtype=bool)
        t += 1

    episode_of = np.concatenate(rows)
    order = np.argsort(episode_of, kind="stable")  # by episode, then by t (rows are time-major)
    length = np.bincount(episode_of, minlength=N)
    starts = np.concatenate([[0], np.cumsum(length)])
    X, PHI, UR, UA, R = (np.concatenate(col)[order] for col in cols)
    out = []
    for i, sp in enumerate(specs):
        a, b, L = int(starts[i]), int(starts[i + 1]), int(length[i])
        out.append(Episode(
            episode_id=int(sp.episode_id), iteration=int(sp.iteration), theta=theta[i].copy(),
            sigma=sigma[i].copy(), horizon=int(sp.horizon), x=X[a:b], phi=PHI[a:b],
            eps=EPS[i, :L].copy(), u_raw=UR[a:b], u_applied=UA[a:b],
            r=R[a:b], terminal=bool(ended_terminal[i]), worker=worker,
            exploration=sp.exploration, factor=None if sp.factor is None else np.array(sp.factor, dtype=float),
        ))
    return out


@dataclass
class Evaluation:
    """Returns of deterministic (eps = 0) runs."""

    discounted_returns: np.ndarray  #: (n_runs,) sum_t gamma^t r_t
    returns: np.ndarray  #: (n_runs,) sum_t r_t
    lengths: np.ndarray  #: (n_runs,) executed steps

    @property
    def mean_discounted_return(self) -> float:
        return float(np.mean(self.discounted_returns))

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))


def deterministic_episodes(model: BatchModel, policy: LinearGaussianPolicy, thetas: np.ndarray,
                           horizon: int, gamma: float, rng: np.random.Generator,
                           reward_fns: RewardFns,
                           on_states: Callable[[np.ndarray], None] | None = None) -> dict[str, np.ndarray]:
    """Run the mean controller (eps = 0) of each row of ``thetas`` (N, n) for t = 0..horizon.

    One shared ``rng`` draws the resets and, every step, the process noise of all N runs (fixed
    consumption); the terminal state's reward counts, then the run stops. Returns '<name>_sum'
    and '<name>_disc' (sum_t gamma^t r_t) per reward function, 'length' and 'terminal' (N,).
    ``on_states`` gets, every step, the observations the controllers act on (those of the runs
    still going).
    """
    thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
    if thetas.shape[1] != policy.n_theta:
        raise ValueError(f"thetas must have shape (N, {policy.n_theta}), got {thetas.shape}")
    check_int("horizon", horizon, 0)
    if not (np.isfinite(gamma) and 0.0 <= gamma <= 1.0):
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    if policy.obs_dim != model.obs_dim or policy.action_dim != model.action_dim:
        raise ValueError(f"policy (obs_dim={policy.obs_dim}, action_dim={policy.action_dim}) "
                         f"does not fit model {model.name}")
    n = thetas.shape[0]
    saturate = saturation(model.u_low, model.u_high)
    disc_w = discount_weights(int(horizon) + 1, gamma)
    s = model.reset(rng.standard_normal((n, model.reset_noise_dim)))
    out = {f"{k}_{a}": np.zeros(n) for k in reward_fns for a in ("sum", "disc")}
    length = np.zeros(n, dtype=int)
    alive = np.ones(n, dtype=bool)
    terminal = np.zeros(n, dtype=bool)
    everyone = True  # no run has stopped yet: whole-array operations, no masks
    for t in range(int(horizon) + 1):
        x = model.observe(s)
        for k, fn in reward_fns.items():
            r = state_reward(model, s, x) if fn is None else fn(x)
            if everyone:
                out[f"{k}_sum"] += r
                out[f"{k}_disc"] += disc_w[t] * r
            else:
                out[f"{k}_sum"][alive] += r[alive]
                out[f"{k}_disc"][alive] += disc_w[t] * r[alive]
        if everyone:
            length += 1
        else:
            length[alive] += 1
        if terminal.any():
            alive &= ~terminal  # the terminal state's reward counts, then the run stops
            everyone = False
        if t == horizon or not alive.any():
            break
        if on_states is not None:
            on_states(x if everyone else x[alive])
        u = saturate(policy.mean_action(thetas, policy.features(x)))
        w = rng.standard_normal((n, model.noise_dim))  # drawn for all runs: fixed consumption
        if everyone:
            s, term = model.step(s, u, w)
            terminal = np.array(term, dtype=bool)
            continue
        idx = np.flatnonzero(alive)
        s_new, term = model.step(s[idx], u[idx], w[idx])
        s = s.copy()
        s[idx] = s_new
        terminal[idx] = np.asarray(term, dtype=bool)
    out["length"] = length
    out["terminal"] = terminal
    return out


def evaluate(model: BatchModel, policy: LinearGaussianPolicy, theta: np.ndarray, n_runs: int,
             horizon: int, gamma: float, seed: int = 0,
             reward_fn: Callable[[np.ndarray], np.ndarray] | None = None) -> Evaluation:
    """Run the mean controller (eps = 0) n_runs times for t = 0..horizon with one shared rng."""
    check_int("evaluate.n_runs", n_runs, 1)
    check_int("evaluate.horizon", horizon, 0)
    if not (np.isfinite(gamma) and 0.0 <= gamma <= 1.0):
        raise ValueError(f"evaluate.gamma must be in [0, 1], got {gamma}")
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (policy.n_theta,):
        raise ValueError(f"evaluate.theta must have shape ({policy.n_theta},), got {theta.shape}")
    out = deterministic_episodes(model, policy, np.repeat(theta[None, :], int(n_runs), axis=0), horizon,
                                 gamma, np.random.default_rng(seed), {"r": reward_fn})
    return Evaluation(out["r_disc"], out["r_sum"], out["length"])


def collect_iteration(model: BatchModel, policy: LinearGaussianPolicy,
                      learner: Learner) -> tuple[list[Episode], float]:
    """Ask every spec of the current iteration, roll them out, tell them, until the learner is
    ready; returns the episodes it used and the wall seconds spent in rollouts."""
    used: list[Episode] = []
    sim = 0.0
    while not learner.ready:
        specs = []
        while (spec := learner.ask()) is not None:
            specs.append(spec)
        if not specs:
            raise RuntimeError("learner is not ready and hands out no specs")
        t0 = time.perf_counter()
        batch = rollout(model, policy, specs)
        sim += time.perf_counter() - t0
        for ep in batch:
            if learner.tell(ep) is Told.USED:
                used.append(ep)
    return used, sim


def train(model: BatchModel, policy: LinearGaussianPolicy, learner: Learner, iterations: int,
          callback: Callable[[IterationResult], None] | None = None) -> list[IterationResult]:
    """Pure batch loop: ask every spec, roll out, tell, update; ``iterations`` times."""
    check_int("train.iterations", iterations, 0)
    results = []
    for _ in range(int(iterations)):
        collect_iteration(model, policy, learner)
        res = learner.update()
        results.append(res)
        if callback is not None:
            callback(res)
    return results

