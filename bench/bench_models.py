"""Batch simulation throughput of each model (system-steps per second at N = 1, 100, 1000).

Also the ratio of the batch helicopter against a per-step pure-Python loop of the same equations.
Run: .venv/bin/python bench/bench_models.py
"""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mcem_ros.models.helicopter import Helicopter, competition_action  # noqa: E402
from mcem_ros.models.mdp2d import MDP2D  # noqa: E402
from mcem_ros.models.robba import Robba  # noqa: E402


def steps_per_second(model, n: int, min_time: float = 0.5) -> float:
    rng = np.random.default_rng(0)
    s = model.reset(rng.standard_normal((n, model.reset_noise_dim)))
    u = np.zeros((n, model.action_dim))
    if isinstance(model, Helicopter):
        u[:, 3] = 0.23
    w = rng.standard_normal((n, model.noise_dim))
    steps, t0 = 0, time.perf_counter()
    while True:
        for _ in range(20):
            s, _ = model.step(s, u, w)
        steps += 20
        el = time.perf_counter() - t0
        if el >= min_time:
            return steps * n / el


def python_heli_step(st, a, g):
    """One control step of the hover equations, scalar Python (math module), for the ratio."""
    vel, pos, om, q, n = st
    std = (0.1941, 0.2975, 0.6058, 0.1508, 0.2492, 0.0734)
    n = [0.8 * n[i] + 0.4 * std[i] * g[i] for i in range(6)]
    h = 0.01
    for _ in range(10):
        pos = [pos[i] + h * vel[i] for i in range(3)]
        x, y, z, w = q
        r = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
             [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
             [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
        uvw = [r[0][i] * vel[0] + r[1][i] * vel[1] + r[2][i] * vel[2] for i in range(3)]
        f = (-0.18 * uvw[0] + n[0], -0.43 * uvw[1] - 0.54 + n[1], -0.49 * uvw[2] - 42.15 * a[3] + n[2])
        fw = [r[i][0] * f[0] + r[i][1] * f[1] + r[i][2] * f[2] for i in range(3)]
        vel = [vel[0] + h * fw[0], vel[1] + h * fw[1], vel[2] + h * (fw[2] + 9.81)]
        rv = (h * om[0], h * om[1], h * om[2])
        ang = math.sqrt(rv[0] ** 2 + rv[1] ** 2 + rv[2] ** 2)
        if ang < 1e-4:
            d = (rv[0] / 2, rv[1] / 2, rv[2] / 2)
            d = d + (math.sqrt(1 - d[0] ** 2 - d[1] ** 2 - d[2] ** 2),)
        else:
            sh = math.sin(ang / 2) / ang
            d = (rv[0] * sh, rv[1] * sh, rv[2] * sh, math.cos(ang / 2))
        q = [w * d[0] + x * d[3] + y * d[2] - z * d[1], w * d[1] - x * d[2] + y * d[3] + z * d[0],
             w * d[2] + x * d[1] - y * d[0] + z * d[3], w * d[3] - x * d[0] - y * d[1] - z * d[2]]
        om = [om[0] + h * (-12.78 * om[0] + 33.04 * a[0] + n[3]),
              om[1] + h * (-10.12 * om[1] - 33.32 * a[1] + n[4]),
              om[2] + h * (-8.16 * om[2] + 70.54 * a[2] + n[5])]
    return vel, pos, om, q, n


def python_heli_rate(min_time: float = 0.5) -> float:
    st = ([0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0, 0.0, 0.0, 1.0], [0.0] * 6)
    a = (0.0, 0.0, 0.0, 0.23)
    g = (0.1, -0.2, 0.3, 0.0, 0.1, -0.1)
    steps, t0 = 0, time.perf_counter()
    while True:
        for _ in range(100):
            st = python_heli_step(st, a, g)
        steps += 100
        el = time.perf_counter() - t0
        if el >= min_time:
            return steps / el


def main() -> None:
    models = [("mdp2d", MDP2D()), ("helicopter", Helicopter()), ("robba", Robba())]
    print(f"{'model':<12}{'N=1':>14}{'N=100':>14}{'N=1000':>14}   (system-steps/s)")
    rates = {}
    for name, m in models:
        r = [steps_per_second(m, n) for n in (1, 100, 1000)]
        rates[name] = r
        print(f"{name:<12}" + "".join(f"{x:>14.3g}" for x in r))
    py = python_heli_rate()
    print(f"pure-Python helicopter loop: {py:.3g} steps/s")
    for n, x in zip((1, 100, 1000), rates["helicopter"]):
        print(f"helicopter batch N={n}: {x / py:.2f}x the pure-Python loop")
    print(f"targets: mdp2d >= 1e6 at N=1000 -> {rates['mdp2d'][2] / 1e6:.2f} of target; "
          f"helicopter >= 1e5 at N=1000 -> {rates['helicopter'][2] / 1e5:.2f} of target")
    # the competition controller itself is a cheap elementwise formula
    _ = competition_action(np.zeros((1, 12)))


if __name__ == "__main__":
    main()
