"""Batch simulation throughput of each model (system-steps per second at N = 1, 100, 1000).

The numba kernels against the former pure-numpy models (test/numpy_reference_models.py, the
reference the kernels reproduce bit for bit), timed in the same run, and the batch helicopter
against a per-step pure-Python loop of the same equations.
Run: .venv/bin/python bench/bench_models.py   (--profile-rollout: cProfile of rollout's loop)
"""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)
sys.path.insert(0, os.path.join(_ROOT, "test"))

from numpy_reference_models import NumpyHelicopter, NumpyMDP2D, NumpyRobba  # noqa: E402

from mcem_ros.models.helicopter import Helicopter, competition_action  # noqa: E402
from mcem_ros.models.jit import compile_seconds  # noqa: E402
from mcem_ros.models.mdp2d import MDP2D  # noqa: E402
from mcem_ros.models.robba import Robba  # noqa: E402


def steps_per_second(model, n: int, min_time: float = 0.3) -> float:
    """System-steps per second of model.step on a batch of n (fixed action and noise)."""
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
            hx, hy, hz = rv[0] / 2, rv[1] / 2, rv[2] / 2
            d = (hx, hy, hz, math.sqrt(1 - hx ** 2 - hy ** 2 - hz ** 2))
        else:
            sh = math.sin(ang / 2) / ang
            d = (rv[0] * sh, rv[1] * sh, rv[2] * sh, math.cos(ang / 2))
        q = [w * d[0] + x * d[3] + y * d[2] - z * d[1], w * d[1] - x * d[2] + y * d[3] + z * d[0],
             w * d[2] + x * d[1] - y * d[0] + z * d[3], w * d[3] - x * d[0] - y * d[1] - z * d[2]]
        om = [om[0] + h * (-12.78 * om[0] + 33.04 * a[0] + n[3]),
              om[1] + h * (-10.12 * om[1] - 33.32 * a[1] + n[4]),
              om[2] + h * (-8.16 * om[2] + 70.54 * a[2] + n[5])]
    return vel, pos, om, q, n


def python_heli_rate(min_time: float = 0.3) -> float:
    """Steps per second of :func:`python_heli_step`, measured for at least ``min_time`` s."""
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


#: system-steps/s of the former pure-numpy models, measured with this script on the unmodified
#: code before the kernels (same machine, 2 shared cores; for the record, the ratios below
#: use the numpy reference timed in the same run instead)
DOCUMENTED_NUMPY_BASELINE = {
    "mdp2d": (1.1e5, 1.08e7, 6.34e7),
    "helicopter": (958.0, 8.52e4, 4.12e5),
    "robba": (3.68e3, 3.1e5, 1.27e6),
}
DOCUMENTED_PYTHON_LOOP = 2.83e4


def profile_rollout(n_episodes: int = 100, horizon: int = 200) -> None:
    """cProfile of mcem_ros.learning.rollout.rollout on helicopter episodes: where a loop step's time goes."""
    import cProfile
    import io
    import pstats

    from mcem_ros.learning.learner import EpisodeSpec
    from mcem_ros.learning.rollout import rollout
    from mcem_ros.learning.tasks import make_policy
    from mcem_ros.models.helicopter import HELI_BLOCKS, competition_theta

    m = Helicopter()
    pol = make_policy(HELI_BLOCKS, 12)
    for n in (1, n_episodes, 10 * n_episodes):
        specs = [EpisodeSpec(i, 0, competition_theta(), np.full(12, 0.001), horizon, 7)
                 for i in range(n)]
        rollout(m, pol, specs[:1])
        t0 = time.perf_counter()
        eps = rollout(m, pol, specs)
        el = time.perf_counter() - t0
        steps = sum(len(e.r) for e in eps)
        print(f"rollout of {n} helicopter episodes x {horizon} steps: {el / horizon * 1e6:.0f} us per "
              f"loop step, {el / steps * 1e6:.2f} us per system-step")
    specs = [EpisodeSpec(i, 0, competition_theta(), np.full(12, 0.001), horizon, 7)
             for i in range(n_episodes)]
    prof = cProfile.Profile()
    prof.enable()
    rollout(m, pol, specs)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
    print(out.getvalue())


def main() -> None:
    """Print the batch models' step rates and their ratios to scalar Python."""
    if "--profile-rollout" in sys.argv[1:]:
        profile_rollout()
        return
    sizes = (1, 100, 1000)
    t0 = time.perf_counter()
    models = [("mdp2d", MDP2D(), NumpyMDP2D()), ("helicopter", Helicopter(), NumpyHelicopter()),
              ("robba", Robba(), NumpyRobba())]
    print(f"kernels ready in {time.perf_counter() - t0:.2f} s (compile or disk-cache load: "
          + ", ".join(f"{k} {v:.2f} s" for k, v in compile_seconds().items()) + ")")
    print(f"{'model':<12}{'impl':<8}" + "".join(f"{'N=' + str(n):>12}" for n in sizes)
          + "   (system-steps/s)")
    new, ref = {}, {}
    for name, m, m_ref in models:
        new[name] = [steps_per_second(m, n) for n in sizes]
        ref[name] = [steps_per_second(m_ref, n) for n in sizes]
        print(f"{name:<12}{'numba':<8}" + "".join(f"{x:>12.3g}" for x in new[name]))
        print(f"{'':<12}{'numpy':<8}" + "".join(f"{x:>12.3g}" for x in ref[name]))
        print(f"{'':<12}{'ratio':<8}" + "".join(f"{a / b:>11.1f}x" for a, b in zip(new[name], ref[name]))
              + "   (vs documented baseline: "
              + ", ".join(f"{a / b:.1f}x" for a, b in zip(new[name], DOCUMENTED_NUMPY_BASELINE[name]))
              + ")")
    py = python_heli_rate()
    print(f"pure-Python helicopter loop: {py:.3g} steps/s (documented: {DOCUMENTED_PYTHON_LOOP:.3g})")
    for n, x in zip(sizes, new["helicopter"]):
        print(f"helicopter batch N={n}: {x / py:.2f}x the pure-Python loop")
    heli, r, d = new["helicopter"], new["robba"], new["mdp2d"]
    checks = [
        ("helicopter >= 5e4 steps/s at N=1", heli[0] / 5e4),
        ("helicopter N=1 >= 2x the pure-Python loop", heli[0] / py / 2.0),
        ("helicopter >= 3e6 system-steps/s at N=1000", heli[2] / 3e6),
        ("helicopter N=1000 >= 10x numpy", heli[2] / ref["helicopter"][2] / 10.0),
        ("robba N=1 >= 10x numpy", r[0] / ref["robba"][0] / 10.0),
        ("robba N=100 >= 10x numpy", r[1] / ref["robba"][1] / 10.0),
        ("mdp2d N=1 >= 10x numpy", d[0] / ref["mdp2d"][0] / 10.0),
        ("mdp2d N=100 >= 10x numpy", d[1] / ref["mdp2d"][1] / 10.0),
        ("mdp2d >= 1e6 at N=1000", d[2] / 1e6),
        ("helicopter >= 1e5 at N=1000", heli[2] / 1e5),
    ]
    for label, frac in checks:
        print(f"target {label}: {frac:.2f} of target ({'met' if frac >= 1.0 else 'MISSED'})")
    # the competition controller itself is a cheap elementwise formula
    _ = competition_action(np.zeros((1, 12)))


if __name__ == "__main__":
    main()
