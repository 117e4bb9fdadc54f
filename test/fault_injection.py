"""The tests' faults for child processes (test/faults/sitecustomize.py installs them there)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Dict

#: the folder whose sitecustomize installs the faults
FAULTS = Path(__file__).resolve().parent / "faults"
#: "N" or "N:SIGNAL": the signal right after the learner's checkpoint of iteration N
KILL_AFTER_CHECKPOINT = "MCEM_TEST_KILL_AFTER_CHECKPOINT"
#: "N": the learner's checkpoint of iteration N (and every later one) fails with ENOSPC
FULL_DISK = "MCEM_TEST_FULL_DISK"


def fault_env(**faults: str) -> Dict[str, str]:
    """The environment of a child process with these faults (names of this module's variables,
    lower case: ``kill_after_checkpoint="2:SIGTERM"``)."""
    env = {globals()[k.upper()]: v for k, v in faults.items()}
    path = os.environ.get("PYTHONPATH", "")
    env["PYTHONPATH"] = str(FAULTS) + (os.pathsep + path if path else "")
    return env
