"""Horizon and reward-weight schedules: MCEM's geometric a(T), b(t) and PoWER's fixed H."""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from mcem_ros.core.checks import check_int


@runtime_checkable
class Schedule(Protocol):
    """What the M-step and the learner need from a schedule."""

    name: str

    def sample_horizon(self, rng: np.random.Generator) -> int:
        """Draw the horizon T of one episode (it runs t = 0..T)."""

    def b(self, t: np.ndarray) -> np.ndarray:
        """Reward weights b(t) for integer steps t."""

    def to_spec(self) -> dict[str, Any]:
        """Plain dict that :func:`schedule_from_spec` turns back into this schedule."""


class GeometricSchedule:
    """MCEM (eqs 5-6): T ~ a(T) = (1-delta) delta^T, b(t) = (1-gamma/delta)(gamma/delta)^t.

    ``max_horizon`` caps T at T_max by censoring: every draw T > T_max becomes T_max. Since
    P(T >= t) = delta^t is unchanged for t <= T_max, the cap only drops the rewards after T_max:
    E_T[sum_{t<=T} b(t) r_t] = (1-gamma/delta) sum_{t<=T_max} gamma^t r_t.
    """

    name = "mcem"

    def __init__(self, gamma: float, delta: float, max_horizon: int | None = None) -> None:
        gamma, delta = float(gamma), float(delta)
        if not (np.isfinite(delta) and 0.0 < delta < 1.0):
            raise ValueError(f"GeometricSchedule.delta must be in (0, 1), got {delta}")
        if not (np.isfinite(gamma) and 0.0 <= gamma < delta):
            raise ValueError(
                f"GeometricSchedule.gamma must be in [0, delta) = [0, {delta}), got {gamma}"
            )
        if max_horizon is not None:
            if int(max_horizon) != max_horizon or max_horizon < 0:
                raise ValueError(
                    f"GeometricSchedule.max_horizon must be an integer >= 0 or None, got {max_horizon}"
                )
            max_horizon = int(max_horizon)
        self.gamma, self.delta, self.max_horizon = gamma, delta, max_horizon

    def a(self, T: np.ndarray) -> np.ndarray:
        """Horizon prior a(T) = (1-delta) delta^T (eq 5), with the censored mass on T_max."""
        T = np.asarray(T)
        p = (1.0 - self.delta) * self.delta ** T.astype(float)
        if self.max_horizon is not None:
            p = np.where(T > self.max_horizon, 0.0, p)
            p = np.where(T == self.max_horizon, self.delta ** float(self.max_horizon), p)
        return np.where(T < 0, 0.0, p)

    def sample_horizon(self, rng: np.random.Generator) -> int:
        """T ~ a(T) on {0, 1, ...}, censored at max_horizon."""
        T = int(rng.geometric(1.0 - self.delta)) - 1  # numpy's geometric starts at 1
        if self.max_horizon is not None:
            T = min(T, self.max_horizon)
        return T

    def b(self, t: np.ndarray) -> np.ndarray:
        """b(t) = (1 - gamma/delta)(gamma/delta)^t (eq 6)."""
        ratio = self.gamma / self.delta
        return (1.0 - ratio) * ratio ** np.asarray(t, dtype=float)

    def to_spec(self) -> dict[str, Any]:
        return {"type": self.name, "gamma": self.gamma, "delta": self.delta,
                "max_horizon": self.max_horizon}

    def __repr__(self) -> str:
        return f"GeometricSchedule(gamma={self.gamma}, delta={self.delta}, max_horizon={self.max_horizon})"


class FixedSchedule:
    """PoWER (section 4): a(T) = 1[T = H], b(t) = 1/(1+H)."""

    name = "power"

    def __init__(self, H: int) -> None:
        check_int("FixedSchedule.H", H, 0)
        self.H = int(H)

    def sample_horizon(self, rng: np.random.Generator) -> int:
        """Always H (the generator is not used)."""
        return self.H

    def b(self, t: np.ndarray) -> np.ndarray:
        """b(t) = 1/(1+H) for every t."""
        return np.full(np.shape(t), 1.0 / (1.0 + self.H))

    def to_spec(self) -> dict[str, Any]:
        return {"type": self.name, "H": self.H}

    def __repr__(self) -> str:
        return f"FixedSchedule(H={self.H})"


def make_schedule(algorithm: str, gamma: float, delta: float, horizon: int,
                  max_horizon: int = 0) -> GeometricSchedule | FixedSchedule:
    """The schedule of the learner parameters: 'mcem' (gamma, delta, max_horizon; 0 = no cap)
    or 'power' (horizon H)."""
    if algorithm == "mcem":
        return GeometricSchedule(gamma, delta, int(max_horizon) if max_horizon else None)
    if algorithm == "power":
        return FixedSchedule(horizon)
    raise ValueError(f"algorithm = {algorithm!r}: allowed 'mcem', 'power'")


def schedule_from_spec(spec: dict[str, Any]) -> GeometricSchedule | FixedSchedule:
    """{'type': 'mcem', 'gamma', 'delta', 'max_horizon'?} or {'type': 'power', 'H'}."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise ValueError(f"schedule spec must be a dict with 'type' in ('mcem', 'power'), got {spec!r}")
    kind = str(spec["type"]).lower()
    rest = {k: v for k, v in spec.items() if k != "type"}
    try:
        if kind == "mcem":
            return GeometricSchedule(**rest)
        if kind == "power":
            return FixedSchedule(**rest)
    except TypeError as exc:
        raise ValueError(f"schedule spec {spec!r}: {exc}") from None
    raise ValueError(f"schedule.type must be 'mcem' or 'power', got {spec['type']!r}")
