"""Per-episode random streams, so that a run is reproducible wherever its episodes execute."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class EpisodeStreams(NamedTuple):
    """The three independent generators of one episode."""

    horizon: np.random.Generator  #: the learner draws T ~ a(T) from it
    policy: np.random.Generator  #: the controller draws eps_t from it
    dynamics: np.random.Generator  #: the simulator draws reset and process noise from it


def episode_streams(run_seed: int, episode_id: int) -> EpisodeStreams:
    """Streams derived from (run_seed, episode_id) alone; the same on every process."""
    if run_seed < 0 or episode_id < 0:
        raise ValueError(f"run_seed and episode_id must be >= 0, got {run_seed}, {episode_id}")
    seqs = np.random.SeedSequence([int(run_seed), int(episode_id)]).spawn(3)
    return EpisodeStreams(*(np.random.default_rng(s) for s in seqs))
