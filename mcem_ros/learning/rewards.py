"""Reward validation: rewards are probabilities in the model, so they must be >= 0 and finite.

A negative-valued task reward is accepted only through a named transform:
``none`` (reject r < 0), ``exp`` (r' = exp(scale * r)), ``shift`` (r' = scale * (r + shift), must
end up >= 0), ``clip`` (r' = max(r, 0)). Non-finite rewards are always rejected.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

TRANSFORMS = ("none", "exp", "shift", "clip")


@dataclass(frozen=True)
class RewardTransform:
    """Named map from the task's reward to the learning reward r >= 0."""

    name: str = "none"
    shift: float = 0.0
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in TRANSFORMS:
            raise ValueError(f"RewardTransform.name must be one of {TRANSFORMS}, got {self.name!r}")
        if not np.isfinite(self.shift):
            raise ValueError(f"RewardTransform.shift must be finite, got {self.shift}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"RewardTransform.scale must be finite and > 0, got {self.scale}")

    @property
    def identity(self) -> bool:
        return self.name == "none"

    def apply(self, r: np.ndarray, episode_id: int | None = None) -> np.ndarray:
        """Validated, transformed rewards; ValueError naming the episode and step otherwise."""
        r = np.asarray(r, dtype=float)
        where = "" if episode_id is None else f"episode {episode_id} "
        bad = np.flatnonzero(~np.isfinite(r))
        if bad.size:
            t = int(bad[0])
            raise ValueError(f"reward of {where}step {t} is {r[t]}: rewards must be finite")
        if self.name == "exp":
            out = np.exp(self.scale * r)
        elif self.name == "shift":
            out = self.scale * (r + self.shift)
        elif self.name == "clip":
            out = np.maximum(r, 0.0)
        else:
            out = r
        neg = np.flatnonzero(out < 0.0)
        if neg.size:
            t = int(neg[0])
            hint = ("configure a reward transform (exp, shift, clip)" if self.name == "none"
                    else f"reward_transform shift={self.shift} is too small")
            raise ValueError(
                f"reward of {where}step {t} is {r[t]} (after '{self.name}': {out[t]}): "
                f"rewards must be >= 0; {hint}"
            )
        return out

    def to_spec(self) -> dict[str, Any]:
        return {"name": self.name, "shift": self.shift, "scale": self.scale}


def make_transform(spec: None | str | dict[str, Any] | RewardTransform) -> RewardTransform:
    """RewardTransform from None, a name, a dict {'name', 'shift'?, 'scale'?} or itself."""
    if spec is None:
        return RewardTransform()
    if isinstance(spec, RewardTransform):
        return spec
    if isinstance(spec, str):
        return RewardTransform(spec)
    if isinstance(spec, dict):
        unknown = set(spec) - {"name", "shift", "scale"}
        if unknown:
            raise ValueError(f"reward_transform: unknown keys {sorted(unknown)}")
        return RewardTransform(str(spec.get("name", "none")), float(spec.get("shift", 0.0)),
                               float(spec.get("scale", 1.0)))
    raise ValueError(f"reward_transform must be None, a name in {TRANSFORMS} or a dict, got {spec!r}")
