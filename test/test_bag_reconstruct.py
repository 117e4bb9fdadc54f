"""Episodes rebuilt from bags equal the recorded ones exactly; incomplete ones are counted."""
from __future__ import annotations

import numpy as np
import pytest

from mcem_ros.bag.export import episode_records, records_for, write_episodes
from mcem_ros.bag.reader import split_topic
from mcem_ros.bag.reconstruct import episodes_from_bags, reconstruct, worker_of
from mcem_ros.bag.writer import BagWriter

from helpers import assert_episodes_equal, by_id, synthetic_episodes


def _write(path, recs):
    with BagWriter(path) as w:
        for r in recs:
            w.write(*r)
    return path


def test_round_trip_exact(tmp_path):
    eps = synthetic_episodes(25, seed=1, obs_dim=3, actions=2)
    rec = reconstruct(write_episodes(tmp_path / "b", eps, run_seed=9))
    assert rec.skipped == []
    assert_episodes_equal(rec.episodes, eps)
    assert set(rec.run_seeds.values()) == {9}


def test_fleet_namespaces_with_colliding_stamps(tmp_path):
    """Two workers, same stamps: rewards join steps per namespace."""
    a = synthetic_episodes(6, seed=2, worker="/w0")
    b = synthetic_episodes(6, seed=3, worker="/w1", first_id=100)
    ra = list(records_for(a, namespace="/w0"))
    rb = list(records_for(b, namespace="/w1"))  # same start time: identical header stamps
    recs = sorted(ra + rb, key=lambda r: r[3])
    rec = reconstruct(_write(tmp_path / "b", recs))
    assert rec.skipped == []
    assert_episodes_equal(rec.episodes, by_id(a + b))
    assert {worker_of(r[0]) for r in recs} == {"/w0", "/w1"}


def test_reordered_messages(tmp_path):
    """Within each episode the messages arrive in random order (policy last, rewards late)."""
    eps = synthetic_episodes(10, seed=4)
    rng = np.random.default_rng(0)
    recs = []
    t0 = 1_000_000_000
    for ep in eps:
        part = episode_records(ep, t0_ns=t0)
        times = sorted(r[3] for r in part)
        order = rng.permutation(len(part))
        recs += [(part[i][0], part[i][1], part[i][2], times[j]) for j, i in enumerate(order)]
        t0 = times[-1] + 1000
    rec = reconstruct(_write(tmp_path / "b", recs))
    assert rec.skipped == []
    assert_episodes_equal(rec.episodes, eps)


def test_incomplete_episodes_skipped_with_reasons(tmp_path):
    eps = synthetic_episodes(8, seed=5, max_len=6)
    for e in eps:
        e.horizon = max(e.horizon, e.length)  # room for every length
    eps[5].aborted, eps[5].reason = True, "watchdog timeout"
    recs = []
    t0 = 10**12
    for ep in eps:
        part = episode_records(ep, t0_ns=t0)
        t0 = part[-1][3] + 10**7
        kinds = [split_topic(r[0])[1] for r in part]
        if ep.episode_id == 1:  # a reward lost
            part.pop(kinds.index("reward"))
        elif ep.episode_id == 2:  # a step lost
            part.pop(len(kinds) - 1 - kinds[::-1].index("steps"))
        elif ep.episode_id == 3:  # no policy recorded (recorder started late)
            part.pop(kinds.index("policy"))
        elif ep.episode_id == 7:  # recording stopped mid-episode
            part = part[:-1]
        recs += part
    rec = reconstruct(_write(tmp_path / "b", recs))
    assert_episodes_equal(rec.episodes, [eps[i] for i in (0, 4, 6)])
    reasons = {s.episode_id: s.reason for s in rec.skipped}
    assert sorted(reasons) == [1, 2, 3, 5, 7]
    assert reasons[1].startswith("missing rewards") and reasons[2].startswith("missing 1 of")
    assert "policy" in reasons[3] and reasons[5] == "aborted: watchdog timeout"
    assert "END/ABORT" in reasons[7]
    assert rec.skipped_counts == {"missing rewards": 1, "missing steps": 1, "aborted": 1,
                                  "no policy assignment seen": 1,
                                  "no END/ABORT event (recording stopped mid-episode)": 1}


def test_several_bags_dedup_by_run_seed(tmp_path):
    a = synthetic_episodes(4, seed=6)
    b = synthetic_episodes(4, seed=7)  # another run: same ids 0..3, other seed
    pa = write_episodes(tmp_path / "a", a, run_seed=1)
    pb = write_episodes(tmp_path / "b", b, run_seed=2)
    pa2 = write_episodes(tmp_path / "a_copy", a, run_seed=1)
    rec = reconstruct([pa, pb, pa2])
    assert_episodes_equal(rec.episodes, a + b)
    assert [s.reason.startswith("duplicate") for s in rec.skipped] == [True] * 4
    assert len([e for e in episodes_from_bags([pa, pb]).episodes if e.iteration == 0]) == 8
    assert [e for e in episodes_from_bags([pa]).episodes if e.iteration == 1] == []
    with pytest.raises(ValueError, match="paths"):
        reconstruct([])
