"""Fault injection of the tests: Python imports this module at start-up when its folder is on
PYTHONPATH (test/fault_injection.py's :func:`fault_env` puts it there for a child process and its
children), and it changes nothing unless the environment asks for a fault.

MCEM_TEST_KILL_AFTER_CHECKPOINT = "N" SIGKILLs the learner's process right after the checkpoint
of iteration N is written (before its stats are published); "N:SIGTERM" (any signal name) sends
that signal to `mcem run` instead (the learner's own process when the run is composed, its
parent with --processes).

MCEM_TEST_FULL_DISK = "N": the disk is full from the checkpoint of iteration N on (writing it
fails with ENOSPC, as every later one does), after the checkpoints before it were written."""
from __future__ import annotations

import errno
import os
import signal
import sys

KILL_AFTER_CHECKPOINT = "MCEM_TEST_KILL_AFTER_CHECKPOINT"
FULL_DISK = "MCEM_TEST_FULL_DISK"


def _run_pid() -> int:
    """`mcem run`: this process, or its parent when this one is the learner node of --processes."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return os.getppid() if spec is not None and spec.name == "mcem_ros.nodes.learner" else os.getpid()


def install_kill_after_checkpoint(when: str) -> None:
    """Wrap Learner.save_checkpoint: after the checkpoint of iteration ``when`` ("N[:SIGNAL]") is
    written, the signal goes out."""
    from mcem_ros.learning.learner import Learner
    it, _, name = when.partition(":")
    save = Learner.save_checkpoint

    def save_then_signal(self, path):  # type: ignore[no-untyped-def]
        save(self, path)
        if str(self.iteration - 1) == it:  # the iteration just finished
            os.kill(_run_pid() if name else os.getpid(), getattr(signal, name or "SIGKILL"))
    Learner.save_checkpoint = save_then_signal  # type: ignore[method-assign]


def install_full_disk(when: str) -> None:
    """From the learner's checkpoint of iteration ``when`` on, the disk is full: that checkpoint
    and every later write of the run folder (stats, theta files) fail with ENOSPC."""
    from mcem_ros.app import runfolder
    from mcem_ros.learning import checkpoint
    write, atomic = checkpoint.write_npz, runfolder.atomic_write
    full: list[bool] = []

    def fail(path):  # type: ignore[no-untyped-def]
        full.append(True)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    def write_npz(path, state):  # type: ignore[no-untyped-def]
        if full or int(state["meta"]["iteration"]) > int(when):
            fail(path)
        write(path, state)

    def atomic_write(path, text):  # type: ignore[no-untyped-def]
        if full:
            fail(path)
        atomic(path, text)
    checkpoint.write_npz = write_npz
    runfolder.atomic_write = atomic_write


if os.environ.get(FULL_DISK):
    install_full_disk(os.environ[FULL_DISK])
if os.environ.get(KILL_AFTER_CHECKPOINT):
    install_kill_after_checkpoint(os.environ[KILL_AFTER_CHECKPOINT])
