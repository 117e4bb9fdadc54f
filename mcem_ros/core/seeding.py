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


def seed_of(w0: float) -> int:
    """The integer seed (0 <= seed < 2**32) that a system seeded by integers (a driver's
    ``reset(seed)``, gymnasium's ``env.reset(seed=)``) takes for the standard normal reset draw
    ``w0``: a hash of its float64 bits, so equal draws give equal seeds on every process."""
    bits = int(np.asarray(w0, dtype=np.float64).reshape(()).view(np.uint64))
    return int(np.random.SeedSequence(bits).generate_state(1, dtype=np.uint32)[0])


def reset_seed(run_seed: int, episode_id: int) -> int:
    """The seed of episode ``episode_id``'s reset: :func:`seed_of` the first draw of its dynamics
    stream, the draw the shipped simulators take their reset noise from."""
    return seed_of(episode_streams(run_seed, episode_id).dynamics.standard_normal((1, 1))[0, 0])
