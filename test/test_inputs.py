"""Bad inputs, in this process (no DDS): each gives one line on stderr and exit code 2, and
changes no file. The cases of test_cli_errors.py that need no subprocess."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Tuple

import pytest

from conftest import REPO

MDP2D = REPO / "config" / "mdp2d.yaml"


def _tree(root: Path) -> Dict[str, Tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """A working folder with the inputs the cases refer to."""
    from mcem_ros.app import runfolder
    from mcem_ros.core.config import load_config
    d = tmp_path_factory.mktemp("inputs")
    # a run folder whose checkpoint is gone (its stats keep 3 iterations)
    run = d / "nockpt"
    runfolder.write_run(run, {"run_id": "0123456789ab", "task": "mdp2d", "config": str(MDP2D),
                              "cfg": load_config(MDP2D), "sets": [], "iterations": 3, "workers": [""],
                              "bags": str(d / "bags")})
    runfolder.write_stats(run, {}, [{"iteration": k, "theta": [5.0, -1.0], "sigma": [1.0, 1.0]} for k in range(3)])
    return d


#: (case, argv of `mcem`, text the one line must contain)
CASES: List[Tuple[str, List[str], str]] = [
    ("resume without its checkpoint", ["run", "--resume", "nockpt", "--iterations", "4"],
     "nockpt/checkpoint.npz is missing, but the run has 3 iteration(s) in stats.json"),
]


@pytest.mark.parametrize("case,argv,expected", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_exit_2(scratch, monkeypatch, capsys, case, argv, expected):
    from mcem_ros import cli
    monkeypatch.chdir(scratch)
    monkeypatch.delenv("MCEM_DEBUG", raising=False)
    before = _tree(scratch)
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert expected in err, err
    assert _tree(scratch) == before, "a file was created or changed"
