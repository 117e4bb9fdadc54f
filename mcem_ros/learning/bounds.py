"""theta_bounds and max_theta_step: the box every theta stays in and the largest change from the
last accepted theta. One rule for the controller, which rejects an assignment outside them, and
for the learner, which clips its update to them (no ROS).

- ``theta_bounds`` = [lo_0, hi_0, lo_1, hi_1, ...], one pair per parameter. Default (an empty
  list): ``theta0 ± k max(|theta0|, sigma0)`` per parameter with k = :data:`DEFAULT_SCALE`
  (a sanity box against gross errors and injected policies; on a robot set the box you checked).
- ``max_theta_step`` = one value for every parameter or one per parameter: |theta_k - last_k|
  may not exceed it (an empty list: no limit).
- sigma_k may not exceed half the width of parameter k's bounds, so that exploration around
  a theta inside the box cannot reach far outside it either.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: k of the default bounds theta0 ± k max(|theta0|, sigma0) (k alone where theta0_k = sigma0_k
#: = 0). In the shipped experiments (docs/results.md) the learner's default settings moved theta
#: at most 4.7 x max(|theta0|, 0.5 |theta0|) from theta0 (2-D MDP from random starts), CMA-ES 8.2 x
DEFAULT_SCALE = 10.0
#: the largest |lo|, |hi| of theta_bounds: theta, the exploration the box allows (sigma at most its
#: half width) and their squares in the M-step stay finite
MAX_BOUND = 1e150

#: the kinds of violation :meth:`ThetaBounds.violation` reports
BOUNDS, STEP, SIGMA = "theta_bounds", "max_theta_step", "sigma"


def _vector(name: str, values: Any, n: int) -> np.ndarray:
    try:
        v = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {values!r}: expected numbers") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} = {np.asarray(values).tolist()}: expected {n} finite numbers")
    return v


@dataclass(frozen=True)
class ThetaBounds:
    """low <= theta <= high per parameter; |theta - last| <= max_step (None: no limit);
    sigma <= (high - low) / 2."""

    low: np.ndarray
    high: np.ndarray
    max_step: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.low).size
        object.__setattr__(self, "low", _vector("theta_bounds low", self.low, n))
        object.__setattr__(self, "high", _vector("theta_bounds high", self.high, n))
        bad = np.flatnonzero(self.low > self.high)
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"theta_bounds[{k}] = [{self.low[k]:g}, {self.high[k]:g}]: "
                             f"lo must be <= hi")
        wide = np.flatnonzero((np.abs(self.low) > MAX_BOUND) | (np.abs(self.high) > MAX_BOUND))
        if wide.size:  # theta and sigma within it, their squares would overflow
            k = int(wide[0])
            raise ValueError(f"theta_bounds[{k}] = [{self.low[k]:g}, {self.high[k]:g}]: allowed values "
                             f"in [-{MAX_BOUND:g}, {MAX_BOUND:g}]")
        if self.max_step is not None:
            step = _vector("max_theta_step", self.max_step, n)
            if np.any(step <= 0):
                raise ValueError(f"max_theta_step = {step.tolist()}: allowed values > 0 (or an "
                                 f"empty list: no limit)")
            object.__setattr__(self, "max_step", step)

    @property
    def n(self) -> int:
        return int(self.low.size)

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def resolve(cls, bounds: Sequence[float], max_step: Sequence[float], n: int,
                theta0: Any = None, sigma0: Any = None, scale: float = DEFAULT_SCALE) -> ThetaBounds:
        """The bounds of the settings ``theta_bounds`` (pairs; empty = the default box from
        ``theta0`` and ``sigma0``, which are then required) and ``max_theta_step`` (one value,
        n values or empty) for ``n`` parameters; ValueError naming the setting and what is allowed."""
        pairs = list(bounds)
        if not pairs and theta0 is None:
            raise ValueError(f"theta_bounds is required: [lo, hi] for each of the {n} parameters "
                             f"(flattened; the default box needs a theta0 of {n} values)")
        if not pairs:
            th = _vector("theta0", theta0, n)
            with np.errstate(over="ignore"):
                half = scale * np.maximum(np.abs(th), _vector("sigma0", sigma0, n))
                half = np.where(half > 0, half, scale)  # theta0_k = sigma0_k = 0
                low, high = th - half, th + half
            if not (np.all(np.abs(low) <= MAX_BOUND) and np.all(np.abs(high) <= MAX_BOUND)):
                top = MAX_BOUND / (scale + 1)
                raise ValueError(f"theta0 = {th.tolist()}: the default theta_bounds (theta0 ± {scale:g} "
                                 f"max(|theta0|, sigma0)) go beyond ±{MAX_BOUND:g}; allowed |theta0_k| and "
                                 f"sigma0_k <= {top:.3g}, or set theta_bounds")
        elif len(pairs) != 2 * n:
            raise ValueError(f"theta_bounds has {len(pairs)} values: allowed {2 * n} ([lo, hi] for "
                             f"each of the {n} parameters, flattened) or none (theta0 ± "
                             f"{scale:g} max(|theta0|, sigma0))")
        else:
            v = _vector("theta_bounds", pairs, 2 * n)
            low, high = v[0::2], v[1::2]
        steps = list(max_step)
        if len(steps) not in (0, 1, n):
            raise ValueError(f"max_theta_step has {len(steps)} values: allowed 1, {n} or none "
                             f"(no limit)")
        step = None if not steps else np.broadcast_to(np.asarray(steps, dtype=float), (n,))
        return cls(low, high, step)

    def to_spec(self) -> dict[str, list[float]]:
        """JSON-able form (checkpoints): {'low', 'high', 'max_step'} ([] = no step limit)."""
        return {"low": self.low.tolist(), "high": self.high.tolist(),
                "max_step": [] if self.max_step is None else self.max_step.tolist()}

    @classmethod
    def from_spec(cls, spec: dict[str, Sequence[float]]) -> ThetaBounds:
        return cls(np.asarray(spec["low"], float), np.asarray(spec["high"], float),
                   np.asarray(spec["max_step"], float) if len(spec.get("max_step", [])) else None)

    def pairs(self) -> list[float]:
        """The ``theta_bounds`` parameter value: [lo_0, hi_0, lo_1, hi_1, ...]."""
        return np.column_stack([self.low, self.high]).reshape(-1).tolist()

    def steps(self) -> list[float]:
        """The ``max_theta_step`` parameter value ([] = no limit)."""
        return [] if self.max_step is None else self.max_step.tolist()

    def describe(self) -> str:
        """One line for logs."""
        box = ", ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in zip(self.low, self.high))
        step = "off" if self.max_step is None else np.array2string(self.max_step, precision=4)
        return f"theta_bounds {box}; max_theta_step {step}"

    # -- the test of "inside" and the clip ------------------------------------------------------
    def violation(self, theta: np.ndarray, sigma: np.ndarray, last: np.ndarray | None = None,
                  names: tuple[str, str] = ("theta", "sigma")) -> tuple[str, str] | None:
        """(kind, text) of the first rule ``theta`` / ``sigma`` breaks (kind: theta_bounds,
        max_theta_step or sigma), or None. ``last``: the last accepted theta (None: none yet);
        ``names``: what the text calls theta and sigma."""
        th, sg = names
        out = np.flatnonzero((theta < self.low) | (theta > self.high))
        if out.size:
            k = int(out[0])
            return BOUNDS, (f"{th}[{k}] = {theta[k]:.6g} is outside theta_bounds[{k}] = "
                            f"[{self.low[k]:.6g}, {self.high[k]:.6g}]")
        if self.max_step is not None and last is not None:
            far = np.flatnonzero(np.abs(theta - last) > self.max_step)
            if far.size:
                k = int(far[0])
                return STEP, (f"{th}[{k}] = {theta[k]:.6g} moves {abs(theta[k] - last[k]):.6g} from the "
                              f"last accepted {last[k]:.6g}, max_theta_step[{k}] = {self.max_step[k]:.6g}")
        wide = np.flatnonzero(sigma > self.half_width)
        if wide.size:
            k = int(wide[0])
            return SIGMA, (f"{sg}[{k}] = {sigma[k]:.6g} exceeds half the width of theta_bounds[{k}], "
                           f"{self.half_width[k]:.6g}")
        return None

    def check_start(self, theta0: np.ndarray, sigma0: np.ndarray) -> str:
        """Why a learner cannot start from ``theta0``, ``sigma0`` inside these bounds ('' = it can)."""
        if np.shape(theta0) != (self.n,):
            return f"theta_bounds are for {self.n} parameters, theta0 has {np.size(theta0)}"
        bad = self.violation(np.asarray(theta0, float), np.asarray(sigma0, float), names=("theta0", "sigma0"))
        return "" if bad is None else bad[1]

    @property
    def half_width(self) -> np.ndarray:
        return (self.high - self.low) / 2.0

    def clip(self, theta: np.ndarray, sigma: np.ndarray,
             last: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, bool]:
        """(theta, sigma, clipped): theta within the bounds and within max_theta_step of
        ``last`` (which must be inside the bounds), sigma within half the width; ``clipped``
        says whether anything changed."""
        lo, hi = self.low, self.high
        if self.max_step is not None and last is not None:
            lo, hi = np.maximum(lo, last - self.max_step), np.minimum(hi, last + self.max_step)
        th = np.clip(theta, lo, hi)
        sig = np.minimum(sigma, self.half_width)
        return th, sig, bool(np.any(th != theta) or np.any(sig != sigma))


def bounds_from_spec(spec: Any) -> ThetaBounds | None:
    """A ThetaBounds, its spec dict, or None (no bounds) as a ThetaBounds or None."""
    if spec is None or isinstance(spec, ThetaBounds):
        return spec
    return ThetaBounds.from_spec(spec)
