"""The one integer check: integers (also integral floats) pass, anything else is one clear line."""
import pytest

from mcem_ros.core.checks import check_int


def test_check_int():
    assert check_int("n", 3) == 3 and check_int("n", 2.0, 1) == 2
    for bad in (True, 1.5, "a", None, -1, float("nan")):
        with pytest.raises(ValueError, match=r"^n must be an integer >= 0, got "):
            check_int("n", bad)
    with pytest.raises(ValueError, match=r"x must be an integer >= 1 \(0 = off\), got 0"):
        check_int("x", 0, 1, " (0 = off)")
