"""Config expressions (mcem_ros.core.expr): the language, its values, and one line per bad input."""
from __future__ import annotations

import math

import pytest

from mcem_ros.core.expr import ExprError, compile_expression


@pytest.mark.parametrize("text, x, u, want", [
    ("1.0", [0.0], [], 1.0),
    ("abs(x[1]) > 0.2", [0.0, -0.3], [], 1.0),
    ("abs(x[1]) > 0.2", [0.0, 0.1], [], 0.0),
    ("exp(-(x[0] - 2) ** 2 - 0.1 * u[0] ** 2)", [2.0], [1.0], math.exp(-0.1)),
    ("0 < x[0] < 1", [0.5], [], 1.0),
    ("0 < x[0] < 1", [1.5], [], 0.0),
    ("x[0] > 1 or not x[1] > 0", [0.0, -1.0], [], 1.0),
    ("x[0] > 1 and x[1] > 0", [2.0, -1.0], [], 0.0),
    ("1 if x[0] > 0 else 2", [-1.0], [], 2.0),
    ("max(x[0], x[1], 0.5) + min(1, 2)", [0.1, 0.2], [], 1.5),
    ("clip(x[0], -1, 1) + atan2(0, 1) + sqrt(4) + cos(pi)", [5.0], [], 2.0),
    ("x[0] % 2 - -x[0] / 4", [3.0], [], 1.75),
])
def test_an_expression_has_the_value_of_its_math(text, x, u, want):
    assert compile_expression("reward.expression", text)(x, u) == pytest.approx(want)


@pytest.mark.parametrize("text, what", [
    ("x[1] >", "not an expression"),
    ("__import__('os').system('true')", "unknown function '__import__('os').system'"),
    ("__import__('os')", "unknown function '__import__'"),
    ("x.__class__", "is not allowed"),
    ("open('f')", "unknown function 'open'"),
    ("y[0]", "unknown name 'y'"),
    ("x", "'x' is a vector: index it"),
    ("x[-1]", "the index must be a whole number >= 0"),
    ("x[0.5]", "the index must be a whole number >= 0"),
    ("'a'", "is not a number"),
    ("[1, 2]", "is not allowed"),
    ("lambda: 1", "is not allowed"),
    ("exp(1, 2)", "exp() takes 1 argument(s), got 2"),
    ("exp(x=1)", "takes no keyword arguments"),
    ("x[0] is None", "the comparison 'Is' is not allowed"),
    ("", "the expression is empty"),
])
def test_a_bad_expression_is_one_line_naming_the_field_and_the_position(text, what):
    with pytest.raises(ExprError) as err:
        compile_expression("end.condition", text, allow_u=False)
    line = str(err.value)
    assert "\n" not in line and line.startswith("end.condition")
    assert what in line
    if what not in ("the expression is empty",):
        assert "column" in line


def test_the_column_points_at_the_fault():
    with pytest.raises(ExprError, match="at column 8"):
        compile_expression("end.condition", "x[0] + foo(1)")


def test_the_end_condition_may_not_use_the_command():
    with pytest.raises(ExprError, match="unknown name 'u'"):
        compile_expression("end.condition", "u[0] > 1", allow_u=False)


def test_an_index_past_the_state_is_found_before_the_run():
    expr = compile_expression("reward.expression", "x[4] + u[1]")
    with pytest.raises(ExprError, match=r"x\[4\] is out of range \(x has 4 values\)"):
        expr.check(obs_dim=4, action_dim=2)
    compile_expression("reward.expression", "x[3] + u[1]").check(obs_dim=4, action_dim=2)


def test_a_math_error_on_a_state_is_one_line_with_the_state():
    expr = compile_expression("reward.expression", "log(x[0])")
    with pytest.raises(ExprError, match=r"math domain error \(x = \[-1.0\]\)"):
        expr([-1.0])


@pytest.mark.parametrize("text", ["(" * 1000 + "1" + ")" * 1000, "1" + "+1" * 5000,
                                  True, None, [1]])
def test_huge_deep_or_non_text_input_is_refused_in_one_line(text):
    with pytest.raises(ExprError) as err:
        compile_expression("reward.expression", text)
    assert len(str(err.value)) < 300 and "\n" not in str(err.value)


def test_a_number_is_a_constant_expression():
    assert compile_expression("reward.expression", 5)([]) == 5.0
