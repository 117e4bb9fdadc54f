"""The models' numba kernels against their former numpy code, and the kernel disk cache."""
from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mcem_ros.models.helicopter import Helicopter, competition_action
from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.models.robba import Robba, RobbaParams
from mcem_ros.models.robba_sensors import RobbaSensors
from numpy_reference_models import NumpyHelicopter, NumpyMDP2D, NumpyRobba, libm_exp

REPO = Path(__file__).resolve().parents[1]


def _same(a, b) -> bool:
    """Bit for bit (same shape, dtype and bits, NaN where NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _unit_quats(rng, n, max_angle):
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    half = 0.5 * rng.uniform(0.0, max_angle, n)
    return np.concatenate([axis * np.sin(half)[:, None], np.cos(half)[:, None]], axis=1)


def _heli_states(rng, n):
    """Hover-like states: some near rest (the small-angle branch), some near the crash limits."""
    s = np.zeros((n, 19))
    s[:, 0:3] = rng.normal(0.0, 1.5, (n, 3))
    s[:, 3:6] = rng.normal(0.0, 6.0, (n, 3))
    s[:, 6:9] = rng.normal(0.0, 1.0, (n, 3))
    s[: n // 4, 6:9] *= 1e-3  # rotation per substep below 1e-4 rad: first-order quaternion
    s[:, 9:13] = _unit_quats(rng, n, 0.6)
    s[:, 13:19] = rng.normal(0.0, 0.3, (n, 6))
    return s


def _assert_trajectories_equal(new, ref, s, make_u, noise_dim, rng, steps):
    """Chains ``steps`` steps of both models from the same s; every output bit for bit."""
    s_new, s_ref = s.copy(), s.copy()
    ever = np.zeros(s.shape[0], dtype=bool)
    for t in range(steps):
        x_new, x_ref = new.observe(s_new), ref.observe(s_ref)
        assert _same(x_new, x_ref), f"observe differs at step {t}"
        assert _same(new.reward(x_new), ref.reward(x_ref)), f"reward differs at step {t}"
        u = make_u(x_new)
        w = rng.standard_normal((s.shape[0], noise_dim))
        (s_new, term_new), (s_ref, term_ref) = new.step(s_new, u, w), ref.step(s_ref, u, w)
        assert _same(s_new, s_ref), f"state differs at step {t}"
        assert _same(term_new, term_ref), f"terminal differs at step {t}"
        ever |= term_new
    assert 0 < ever.sum() < s.shape[0]  # both terminal and running rows were compared
    return s_new


@pytest.mark.parametrize("noise,wind", [(True, (0.0, 0.0)), (True, (1.5, -0.7)), (False, (0.3, 2.0))])
def test_helicopter_kernels_equal_numpy_bitwise(noise, wind):
    rng = np.random.default_rng(11)
    new, ref = Helicopter(noise=noise, wind=wind), NumpyHelicopter(noise=noise, wind=wind)
    s = _heli_states(rng, 400)
    scale = rng.uniform(0.0, 1.0, (400, 1))  # exploration noise on the competition controller
    _assert_trajectories_equal(
        new, ref, s, lambda x: np.clip(competition_action(x) + scale * rng.standard_normal(
            (len(x), 4)), -1.3, 1.3), 6, rng, 40)
    # observations beyond the clip limits, and the reward of arbitrary x
    big = _heli_states(rng, 50)
    big[:, 0:6] *= 10.0
    big[:, 6:9] *= 20.0
    assert _same(new.observe(big), ref.observe(big))
    x = rng.normal(0.0, 2.0, (64, 12))
    assert _same(new.reward(x), ref.reward(x))


def test_robba_kernels_equal_numpy_bitwise():
    rng = np.random.default_rng(12)
    for params in (RobbaParams(), dataclasses.replace(RobbaParams(), substeps=7, wheel_friction=0.01,
                                                      motor_friction=0.002, kick_duration=0.05)):
        new, ref = Robba(params), NumpyRobba(params)
        s = new.reset(rng.standard_normal((300, 2)))
        s[:, :4] += rng.normal(0.0, 0.05, (300, 4))
        s[:100, 4] = rng.uniform(0.0, 0.03, 100)  # kicks ending inside a substep
        theta = new.lqr_gain() * rng.uniform(0.0, 1.5, (300, 1))
        _assert_trajectories_equal(
            new, ref, s, lambda x: np.sum(theta * x, axis=1, keepdims=True)
            + 4.0 * rng.standard_normal((len(x), 1)), 1, rng, 60)
        # the sensors' accelerations (the same kernel) for arbitrary arguments
        a = rng.normal(0.0, 3.0, (4, 50))
        for got, want in zip(new.accelerations(*a), ref.accelerations(*a)):
            assert _same(got, want)
        got = new.accelerations(a[0, 0], a[1, 0], a[2, 0], a[3, 0])
        assert np.shape(got[0]) == () and float(got[0]) == ref.accelerations(*a[:, 0])[0]


def test_robba_sensors_through_the_kernel_equal_numpy_bitwise():
    rng = np.random.default_rng(3)
    new, ref = RobbaSensors(Robba()), RobbaSensors(NumpyRobba())
    s = new.model.reset(rng.standard_normal((40, 2)))
    s[:, :4] += rng.normal(0.0, 0.2, (40, 4))
    s[:20, 4] = 0.0  # half of them after the kick
    z = new.reset(s, rng.standard_normal((40, 1)))
    u, w = rng.uniform(-12.0, 12.0, (40, 1)), rng.standard_normal((40, 5))
    (got, z_got), (want, z_want) = new.measure(s, u, z, w), ref.measure(s, u, z, w)
    assert _same(z_got, z_want)
    for field in ("angular_velocity", "linear_acceleration", "wheel_position", "wheel_velocity"):
        assert _same(getattr(got, field), getattr(want, field)), field


def test_mdp2d_kernel_equals_numpy_with_libm_exp_bitwise():
    rng = np.random.default_rng(13)
    new = MDP2D(goal_terminates=True)
    ref = NumpyMDP2D(goal_terminates=True, exp=libm_exp)
    s = rng.normal(0.0, 0.3, (500, 2))
    s_end = _assert_trajectories_equal(
        new, ref, s, lambda x: -3.0 * x[:, 1:] + 10.0 * rng.standard_normal((len(x), 1)), 2, rng, 40)
    assert np.all(np.isfinite(s_end))
    new, ref = MDP2D(), NumpyMDP2D(exp=libm_exp)
    for _ in range(40):
        u, w = 30.0 * rng.standard_normal((500, 1)), rng.standard_normal((500, 2))
        (s_new, t_new), (s_ref, t_ref) = new.step(s, u, w), ref.step(s, u, w)
        assert _same(s_new, s_ref) and _same(t_new, t_ref) and not t_new.any()
        assert _same(new.reward(s_new), ref.reward(s_ref))
        s = s_new
    # exp(-u) overflows to inf for u < -709: the sigmoid is 0, without a warning
    u = np.array([[-800.0], [800.0], [0.0]])
    with np.errstate(all="raise"):
        sn, _ = MDP2D(sigma_kappa=0.0).step(np.zeros((3, 2)), u, np.zeros((3, 2)))
    assert sn[:, 1].tolist() == [-0.5, 0.5, 0.0]


def test_mdp2d_kernel_within_an_ulp_of_numpy_exp():
    """numpy's SIMD exp (AVX-512 builds) and libm's exp may differ in the last bit of the
    sigmoid; one step then differs by at most a few ulps of the state, nothing else changes."""
    rng = np.random.default_rng(14)
    new, ref = MDP2D(), NumpyMDP2D()
    s = rng.normal(0.0, 1.0, (20000, 2))
    u = 30.0 * rng.standard_normal((20000, 1))
    w = rng.standard_normal((20000, 2))
    a, b = new.step(s, u, w)[0], ref.step(s, u, w)[0]
    tol = 4 * np.spacing(np.maximum(np.abs(b), 1.0))
    assert np.all(np.abs(a - b) <= tol)
    assert (a != b).mean() < 0.01


@pytest.mark.parametrize("make", [MDP2D, Helicopter, Robba])
def test_batch_of_one_and_any_layout_equal_rows(make):
    m = make()
    rng = np.random.default_rng(15)
    n = 37
    s = m.reset(rng.standard_normal((n, m.reset_noise_dim)))
    s = s + 0.01 * rng.standard_normal(s.shape)
    if isinstance(m, Helicopter):
        s[:, 9:13] = _unit_quats(rng, n, 0.3)
    u = np.clip(rng.standard_normal((n, m.action_dim)), m.u_low, m.u_high)
    w = rng.standard_normal((n, m.noise_dim))
    big, tb = m.step(s, u, w)
    for i in (0, 20, n - 1):
        one, t1 = m.step(s[i:i + 1], u[i:i + 1], w[i:i + 1])
        assert _same(one[0], big[i]) and t1[0] == tb[i]
        assert _same(m.observe(one)[0], m.observe(big)[i])
    # non-contiguous, Fortran-ordered, read-only, float32 / int / list inputs are converted
    wide = np.zeros((n, 2 * s.shape[1]))
    wide[:, ::2] = s
    ro = s.copy()
    ro.flags.writeable = False
    for s_in in (wide[:, ::2], np.asfortranarray(s), ro, s.tolist()):
        assert _same(m.step(s_in, u, w)[0], big)
    u32 = u.astype(np.float32)
    assert _same(m.step(s, u32, w)[0], m.step(s, u32.astype(np.float64), w)[0])
    assert _same(m.step(s, np.zeros((n, m.action_dim), dtype=int), w)[0],
                 m.step(s, np.zeros((n, m.action_dim)), w)[0])
    assert m.step(s[:0], u[:0], w[:0])[0].shape == (0, s.shape[1])


@pytest.mark.parametrize("make", [MDP2D, Helicopter, Robba])
def test_bad_shapes_name_the_field(make):
    m = make()
    n = 3
    s = m.reset(np.zeros((n, m.reset_noise_dim)))
    u, w = np.zeros((n, m.action_dim)), np.zeros((n, m.noise_dim))
    with pytest.raises(ValueError, match=r"s must have shape \(N, "):
        m.step(s[:, :-1], u, w)
    with pytest.raises(ValueError, match=r"u must have shape \(N, "):
        m.step(s, np.zeros((n, m.action_dim + 1)), w)
    with pytest.raises(ValueError, match=r"w must have shape \(N, "):
        m.step(s, u, np.zeros(n))
    with pytest.raises(ValueError, match="must share N"):
        m.step(s, u[:2], w)
    with pytest.raises(ValueError, match=r"s must have shape \(N, "):
        m.observe(np.zeros((n, 1)))
    with pytest.raises(ValueError, match=r"x must have shape \(N, "):
        m.reward(np.zeros((n, m.obs_dim + 1)))


def test_every_model_names_its_terminal_reason():
    assert MDP2D().terminal_reason == "goal"
    assert Helicopter().terminal_reason == "crash"
    assert Robba().terminal_reason == "fallen"


def test_terminal_reason_is_part_of_the_protocol():
    from types import SimpleNamespace

    from mcem_ros.models.base import BatchModel
    m = MDP2D()
    members = ("name", "obs_dim", "action_dim", "noise_dim", "reset_noise_dim", "u_low", "u_high",
               "dt", "max_steps", "reset", "step", "observe", "reward")
    bare = SimpleNamespace(**{k: getattr(m, k) for k in members})
    assert not isinstance(bare, BatchModel)
    bare.terminal_reason = m.terminal_reason
    assert isinstance(bare, BatchModel)


# -- the disk cache --------------------------------------------------------------------------

_DIGEST = r"""
import hashlib
import numpy as np
from mcem_ros.models.helicopter import Helicopter
from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.models.robba import Robba


def digest():
    '''sha256 of 30 steps of each model (states, terminals, rewards).'''
    h = hashlib.sha256()
    for m in (MDP2D(), Helicopter(wind=(0.5, 0.1)), Robba()):
        rng = np.random.default_rng(0)
        s = m.reset(rng.standard_normal((20, m.reset_noise_dim)))
        for _ in range(30):
            h.update(m.reward(m.observe(s)).tobytes())
            u = 0.1 * rng.standard_normal((20, m.action_dim))
            s, term = m.step(s, u, rng.standard_normal((20, m.noise_dim)))
            h.update(s.tobytes() + term.tobytes())
    return h.hexdigest()
"""
_RUN = _DIGEST + r"""
from mcem_ros.models.helicopter_kernels import step_rows
print(digest(), sum(step_rows.stats.cache_hits.values()), step_rows.stats.cache_path)
"""


def _digest_here() -> str:
    """The same digest computed in this process."""
    ns: dict = {}
    exec(_DIGEST, ns)
    return ns["digest"]()


#: the modules of mcem_ros outside models/ that the models import (the one integer check)
_MODEL_DEPENDENCIES = ("core/checks.py", "core/seeding.py")


def _package_imports_of_models() -> set:
    """Paths (under mcem_ros/) of the modules outside models/ that models/*.py import at module
    level (an import inside a function runs only when called)."""
    import ast
    out = set()
    for f in (REPO / "mcem_ros" / "models").glob("*.py"):
        for node in ast.parse(f.read_text()).body:
            if isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                if node.level == 0 and mod.startswith("mcem_ros.") and not mod.startswith("mcem_ros.models"):
                    out.add("/".join(mod.split(".")[1:]) + ".py")
                assert node.level == 0 or not mod.startswith("."), f"{f}: relative import out of models/"
    return out


def test_models_import_only_what_the_install_copy_holds():
    assert _package_imports_of_models() == set(_MODEL_DEPENDENCIES)


def _copy_package(dst: Path) -> Path:
    """mcem_ros/__init__.py, the modules the models import (with their packages' __init__.py)
    and mcem_ros/models/*.py copied to dst (no caches): a fresh install of the models alone."""
    (dst / "mcem_ros" / "models").mkdir(parents=True)
    shutil.copy(REPO / "mcem_ros" / "__init__.py", dst / "mcem_ros")
    for name in _MODEL_DEPENDENCIES:
        target = dst / "mcem_ros" / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / "mcem_ros" / name, target)
        init = REPO / "mcem_ros" / Path(name).parent / "__init__.py"
        shutil.copy(init, target.parent / "__init__.py")
    for f in (REPO / "mcem_ros" / "models").glob("*.py"):
        shutil.copy(f, dst / "mcem_ros" / "models")
    return dst / "mcem_ros" / "models"


def _run(src: Path, env_extra: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1", **env_extra)
    return subprocess.run([sys.executable, "-c", _RUN], cwd=str(src), env=env, capture_output=True,
                          text=True, timeout=600)


def test_cache_in_numba_cache_dir_hit_by_a_second_process(tmp_path):
    src, cache = tmp_path / "src", tmp_path / "cache"
    _copy_package(src)
    first = _run(src, {"NUMBA_CACHE_DIR": str(cache)})
    assert first.returncode == 0, first.stderr
    notices = [ln for ln in first.stderr.splitlines() if "compiling" in ln]
    assert len(notices) == 3 and all(str(cache) in ln for ln in notices), first.stderr
    assert any(cache.rglob("*.nbi")) and not any((src / "mcem_ros" / "models").rglob("*.nbi"))
    second = _run(src, {"NUMBA_CACHE_DIR": str(cache)})
    assert second.returncode == 0, second.stderr
    assert "compiling" not in second.stderr, second.stderr
    digest, hits, path = second.stdout.split()
    assert int(hits) >= 1 and path.startswith(str(cache))
    assert digest == first.stdout.split()[0] == _digest_here()


def test_read_only_package_caches_in_the_user_cache(tmp_path):
    """The package's own __pycache__ unusable: numba falls back to $XDG_CACHE_HOME/numba."""
    src, user_cache = tmp_path / "src", tmp_path / "xdg"
    models = _copy_package(src)
    (models / "__pycache__").write_text("not a directory")  # in-tree cache impossible (even for root)
    env = {"HOME": str(tmp_path), "XDG_CACHE_HOME": str(user_cache)}
    first = _run(src, env)
    assert first.returncode == 0, first.stderr
    assert sum("compiling" in ln for ln in first.stderr.splitlines()) == 3, first.stderr
    second = _run(src, env)
    assert second.returncode == 0 and "compiling" not in second.stderr, second.stderr
    digest, hits, path = second.stdout.split()
    assert int(hits) >= 1 and path.startswith(str(user_cache / "numba"))
    assert digest == first.stdout.split()[0] == _digest_here()


def test_nothing_writable_compiles_in_memory(tmp_path):
    """A read-only install with no writable cache anywhere: numba would refuse cache=True."""
    src = tmp_path / "src"
    models = _copy_package(src)
    (models / "__pycache__").write_text("not a directory")  # in-tree cache impossible (even for root)
    blocked = tmp_path / "blocked"
    blocked.write_text("not a directory")  # user-wide cache impossible: its parent is a file
    if os.geteuid() != 0:
        for p in [models, *models.iterdir()]:
            p.chmod(p.stat().st_mode & ~0o222)
    try:
        run = _run(src, {"HOME": str(blocked), "XDG_CACHE_HOME": str(blocked / "cache")})
    finally:
        for p in [models, *models.iterdir()]:
            p.chmod(p.stat().st_mode | 0o200)
    assert run.returncode == 0, run.stderr
    notices = [ln for ln in run.stderr.splitlines() if "compiling" in ln]
    assert len(notices) == 3 and all("no writable cache directory" in ln for ln in notices), run.stderr
    digest, hits, path = run.stdout.split()
    assert digest == _digest_here() and int(hits) == 0 and path == "None"


def test_compiled_kernels_equal_their_python_interpretation(tmp_path):
    """NUMBA_DISABLE_JIT=1 runs the kernels as plain Python (IEEE double arithmetic, libm):
    the machine code must give the same bits (no contraction into fma, no reassociation)."""
    src = tmp_path / "src"
    _copy_package(src)
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1", NUMBA_DISABLE_JIT="1")
    run = subprocess.run([sys.executable, "-c", _DIGEST + "\nprint(digest())"], cwd=str(src),
                         env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "compiling" not in run.stderr
    assert run.stdout.split() == [_digest_here()]
