"""The recorder's acknowledgment of complete episodes and the learner's wait for it, on a fake
clock and without DDS."""
from __future__ import annotations

import pytest

from mcem_ros.control.assembly import DropKind, StepRecord
from mcem_ros.control.recorded import RecordedEpisodes, RecordedGate
from mcem_ros.core.episode import EpisodeSpec

from helpers import synthetic_episodes


def _feed(rec: RecordedEpisodes, ep, worker="/w0", steps=None, rewards=None, policy_last=False):
    """The messages of ``ep`` as the recorder writes them (``steps``/``rewards``: which t)."""
    spec = EpisodeSpec(ep.episode_id, ep.iteration, ep.theta, ep.sigma, ep.horizon, 0, ep.exploration)
    if not policy_last:
        rec.policy(worker, spec)
    for t in range(ep.length) if rewards is None else rewards:  # topics arrive in any order
        rec.reward(worker, 1000 * ep.episode_id + t, float(ep.r[t]), float("nan"))
    for t in range(ep.length) if steps is None else steps:
        rec.step(worker, ep.episode_id, StepRecord(t, 1000 * ep.episode_id + t, ep.x[t], ep.phi[t],
                                                   ep.eps[t], ep.u_raw[t], ep.u_applied[t]))
    if policy_last:
        rec.policy(worker, spec)


def test_the_recorder_acknowledges_an_episode_once_the_bag_holds_all_of_it():
    a, b, c = synthetic_episodes(3, seed=4)
    rec = RecordedEpisodes(timeout=5.0)
    _feed(rec, a)
    _feed(rec, b, rewards=range(b.length - 1), policy_last=True)  # its last reward is late
    _feed(rec, c, steps=range(1, c.length))  # its first step never came
    for ep in (a, b, c):
        rec.end("/w0", ep.episode_id, ep.length, ep.terminal, False, "horizon", 0.0, f"end {ep.episode_id}")
    assert rec.poll(0.0) == [("/w0", a.episode_id, "end 0")] and rec.waiting
    rec.reward("/w0", 1000 * b.episode_id + b.length - 1, 1.0, float("nan"))
    assert rec.poll(1.0) == [("/w0", b.episode_id, "end 1")]
    assert rec.poll(6.0) == [] and not rec.waiting  # c is given up, never acknowledged
    # an aborted episode is not acknowledged, nor a run of it again that misses a step
    d = synthetic_episodes(1, seed=5, first_id=3, max_len=6)[0]
    _feed(rec, d)
    rec.end("/w0", 3, d.length, False, True, "estop", 7.0, "abort")
    assert rec.poll(7.0) == [] and not rec.waiting
    _feed(rec, d, steps=range(1, d.length))
    rec.end("/w0", 3, d.length, False, False, "horizon", 8.0, "end 3")
    assert rec.poll(8.0) == [] and rec.waiting


def test_the_learner_uses_only_acknowledged_episodes():
    a, b, c = synthetic_episodes(3, seed=4)
    gate = RecordedGate(timeout=10.0)
    gate.acked("/w0", b.episode_id, b.length, 0.0)  # the recorder may be faster than the learner
    for ep in (a, b, c):
        gate.hold("/w0", ep, 1.0)
    ready, late = gate.release(1.0)
    assert [(w, e.episode_id) for w, e in ready] == [("/w0", b.episode_id)] and late == []
    gate.acked("/w0", a.episode_id, a.length + 1, 2.0)  # of another run of that id: not this one
    gate.acked("/w1", c.episode_id, c.length, 2.0)  # of another worker
    assert gate.release(2.0) == ([], []) and gate.held == 2
    gate.acked("/w0", c.episode_id, c.length, 3.0)
    assert [e.episode_id for _, e in gate.release(3.0)[0]] == [c.episode_id]
    ready, late = gate.release(11.5)
    assert ready == [] and [(d.worker, d.episode_id, d.kind) for d in late] == [
        ("/w0", a.episode_id, DropKind.NOT_RECORDED)]
    assert late[0].retry and "within 10 s" in late[0].reason  # it runs again under its id
    # a new START forgets an acknowledgment of the earlier run
    gate.acked("/w0", 7, 5, 20.0)
    gate.started("/w0", 7)
    ep = synthetic_episodes(1, seed=1, first_id=7, max_len=5)[0]
    gate.hold("/w0", ep, 21.0)
    assert gate.release(21.0) == ([], [])
    with pytest.raises(ValueError, match="recorded_timeout"):
        RecordedGate(0.0)
