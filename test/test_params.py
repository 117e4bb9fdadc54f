"""The one parameter table form (mcem_ros.core.params): a row's check, the typed Params of
declare_fields, and docs/parameters.md generated from the tables."""
from __future__ import annotations

import pytest

from mcem_ros.core.params import Field, check_values


def test_a_row_checks_type_and_range_in_one_line():
    rate = Field("rate_hz", "float", 10.0, "rate", 0.1, 2000.0)
    assert rate.check(5) == 5.0 and isinstance(rate.check(5), float)
    with pytest.raises(ValueError, match=r"^node: rate_hz = 0.0: must be in \[0.1, 2000.0\]$"):
        rate.check(0.0, "node: ")
    with pytest.raises(ValueError, match="rate_hz = 'x': must be a number"):
        rate.check("x")
    ids = Field("ids", "int_list", [], "ids", 0, 9)
    assert ids.check([1, 2.0]) == [1, 2]
    with pytest.raises(ValueError, match="ids = \\[1, 2.5\\]: must be a list of integers"):
        ids.check([1, 2.5])
    with pytest.raises(ValueError, match="must be a list of values in \\[0, 9\\]"):
        ids.check([10])
    names = Field("names", "str_list", ["a"], "names", choices=("a", "b"))
    assert names.check(("a", "b")) == ["a", "b"]
    with pytest.raises(ValueError, match="names = \\['c'\\]: must be a list of one of"):
        names.check(["c"])
    with pytest.raises(ValueError, match="type 'list'"):
        Field("x", "list", [], "x")


def test_callable_defaults_see_the_rows_before_them():
    table = (Field("mode", "str", "lockstep", "mode", choices=("lockstep", "realtime")),
             Field("gc", "str", lambda c: "episodes" if c["mode"] == "realtime" else "default", "gc"))
    assert check_values(table, {"mode": "realtime"}) == {"mode": "realtime", "gc": "episodes"}
    assert check_values(table, {})["gc"] == "default"


def test_declare_fields_returns_frozen_typed_params(tmp_path, monkeypatch):
    """A node's table as ROS parameters: attribute and mapping access (dotted names too), the
    descriptor's range, and one line naming the parameter and its range for a bad value."""
    import rclpy
    from rclpy.parameter import Parameter
    from mcem_ros.nodes.common import ParameterError, declare_fields

    table = (Field("rate_hz", "float", 10.0, "rate", 0.1, 2000.0, read_only=True),
             Field("reward.expression", "str", "x[0]", "reward"),
             Field("ids", "int_list", [], "ids", 0, None),
             Field("names", "str_list", ["a"], "names"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("params_probe", context=ctx, parameter_overrides=[
            Parameter("rate_hz", value=50)])
        p = declare_fields(node, table)
        assert p.rate_hz == 50.0 and p["reward.expression"] == "x[0]" and p.ids == [] and p.names == ["a"]
        assert p.as_dict() == {"rate_hz": 50.0, "reward.expression": "x[0]", "ids": [], "names": ["a"]}
        with pytest.raises(AttributeError):
            p.rate_hz = 3.0  # type: ignore[misc]
        desc = node.describe_parameter("rate_hz")
        assert desc.read_only and desc.floating_point_range[0].to_value == 2000.0
        node.destroy_node()
        bad = rclpy.create_node("params_bad", context=ctx, parameter_overrides=[
            Parameter("rate_hz", value=0.01)])
        with pytest.raises(ParameterError, match=r"params_bad: parameter 'rate_hz' = 0.01 is outside "
                                                 r"the allowed range \(allowed range \[0.1, 2000.0\]\)"):
            declare_fields(bad, table)
        bad.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_the_docs_parameter_tables_are_generated_from_the_code():
    """docs/parameters.md is what `python -m mcem_ros.app.params_doc --write` writes."""
    from mcem_ros.app.params_doc import DOC, render
    assert DOC.read_text() == render(), "run: python -m mcem_ros.app.params_doc --write"
