"""Expressions of a config: a reward r(x, u) or an end condition on x, written as text.

The text is parsed with Python's own parser (:func:`ast.parse`, which only builds a tree and
runs nothing) and compiled here, node by node, into a closure over a small whitelist: numbers,
the variables ``x`` (the state) and ``u`` (the command) indexed by constant integers, ``pi``
and ``e``, ``+ - * / ** %``, comparisons (chained too), ``and``/``or``/``not``,
``A if C else B``, and the functions of :data:`FUNCTIONS`. Nothing else — no attribute, no
name outside these, no call of anything else — is accepted, and Python's ``eval`` is never
used. A bad expression is one :class:`ExprError` line naming the field and the position.
"""
from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

#: the functions an expression may call, with their arities
FUNCTIONS: dict[str, Callable[..., float]] = {
    "abs": abs, "exp": math.exp, "log": math.log, "sqrt": math.sqrt, "sin": math.sin,
    "cos": math.cos, "tan": math.tan, "atan2": math.atan2, "tanh": math.tanh, "min": min,
    "max": max, "clip": lambda v, lo, hi: min(max(v, lo), hi),
}
#: the constants an expression may name
CONSTANTS = {"pi": math.pi, "e": math.e}
#: the vectors an expression may index
VARIABLES = ("x", "u")
#: the longest expression text accepted (a config line, not a program)
MAX_LENGTH = 2000

_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow, ast.Mod: operator.mod}
_COMPARE = {ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt, ast.GtE: operator.ge,
            ast.Eq: operator.eq, ast.NotEq: operator.ne}

Env = dict[str, Any]  #: {'x': a sequence of numbers, 'u': another}
_Fn = Callable[[Env], Any]


class ExprError(ValueError):
    """An expression that cannot be used; the message names the field and the position."""


@dataclass(frozen=True)
class Expression:
    """A compiled expression: ``expr(x, u)`` is its value (a float; a condition gives 1.0 / 0.0)."""

    field: str
    text: str
    fn: _Fn
    uses_u: bool

    def __call__(self, x: Any, u: Any = ()) -> float:
        try:
            v = self.fn({"x": x, "u": u})
        except IndexError as exc:
            raise ExprError(f"{self.field} = {self.text!r}: {exc}") from None
        except (ValueError, OverflowError, ZeroDivisionError) as exc:
            raise ExprError(f"{self.field} = {self.text!r}: {exc} (x = {list(map(float, x))})") from None
        return float(v)

    def check(self, obs_dim: int, action_dim: int) -> None:
        """ExprError when the expression indexes past the state's or the command's length (a
        math error on these made-up values is no fault: real states decide)."""
        try:
            self.fn({"x": [0.5] * obs_dim, "u": [0.5] * action_dim})
        except IndexError as exc:
            raise ExprError(f"{self.field} = {self.text!r}: {exc}") from None
        except (ValueError, OverflowError, ZeroDivisionError):
            pass


def compile_expression(field: str, text: Any, *, allow_u: bool = True) -> Expression:
    """``text`` compiled; ExprError "<field> = '<text>': <what>, at column N" when it is not an
    expression of this language (``allow_u``: whether it may use the command u)."""
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ExprError(f"{field} = {text!r}: expected an expression (text), e.g. 'abs(x[1]) > 0.2'")
    text = str(text)
    if not text.strip():
        raise ExprError(f"{field}: the expression is empty")
    if len(text) > MAX_LENGTH:
        raise ExprError(f"{field}: the expression has {len(text)} characters (at most {MAX_LENGTH})")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExprError(f"{field} = {text!r}: not an expression ({exc.msg}), at column "
                        f"{exc.offset or 1}") from None
    except (ValueError, RecursionError, MemoryError):
        raise ExprError(f"{field} = {text!r}: not an expression (too deeply nested)") from None
    names = (*VARIABLES,) if allow_u else ("x",)
    compiler = _Compiler(field, text, names)
    try:
        fn = compiler.node(tree.body)
    except RecursionError:
        raise ExprError(f"{field} = {text!r}: too deeply nested") from None
    return Expression(field, text, fn, compiler.uses_u)


class _Compiler:
    """AST node -> closure over the whitelist; anything else is an ExprError at its column."""

    def __init__(self, field: str, text: str, names: Sequence[str]) -> None:
        self.field, self.text, self.names, self.uses_u = field, text, names, False

    def fail(self, node: ast.AST, what: str) -> ExprError:
        col = getattr(node, "col_offset", 0) + 1
        return ExprError(f"{self.field} = {self.text!r}: {what}, at column {col}")

    def node(self, n: ast.AST) -> _Fn:
        if isinstance(n, ast.Constant):
            if isinstance(n.value, bool) or not isinstance(n.value, (int, float)):
                raise self.fail(n, f"{n.value!r} is not a number")
            value = float(n.value)
            return lambda env: value
        if isinstance(n, ast.Name):
            return self.name(n)
        if isinstance(n, ast.Subscript):
            return self.subscript(n)
        if isinstance(n, ast.BinOp) and type(n.op) in _BINARY:
            op, a, b = _BINARY[type(n.op)], self.node(n.left), self.node(n.right)
            return lambda env: op(a(env), b(env))
        if isinstance(n, ast.UnaryOp) and isinstance(n.op, (ast.USub, ast.UAdd, ast.Not)):
            a = self.node(n.operand)
            if isinstance(n.op, ast.Not):
                return lambda env: float(not a(env))
            sign = -1.0 if isinstance(n.op, ast.USub) else 1.0
            return lambda env: sign * a(env)
        if isinstance(n, ast.Compare):
            return self.compare(n)
        if isinstance(n, ast.BoolOp):
            parts = [self.node(v) for v in n.values]
            if isinstance(n.op, ast.And):
                return lambda env: float(all(p(env) for p in parts))
            return lambda env: float(any(p(env) for p in parts))
        if isinstance(n, ast.IfExp):
            c, a, b = self.node(n.test), self.node(n.body), self.node(n.orelse)
            return lambda env: a(env) if c(env) else b(env)
        if isinstance(n, ast.Call):
            return self.call(n)
        raise self.fail(n, f"'{ast.unparse(n)}' is not allowed (numbers, x[i], u[i], + - * / ** %, "
                           f"comparisons, and/or/not, 'a if c else b' and {', '.join(FUNCTIONS)})")

    def name(self, n: ast.Name) -> _Fn:
        if n.id in CONSTANTS:
            value = CONSTANTS[n.id]
            return lambda env: value
        if n.id in self.names:
            raise self.fail(n, f"'{n.id}' is a vector: index it, e.g. {n.id}[0]")
        if n.id in VARIABLES:
            raise self.fail(n, f"unknown name '{n.id}' (this expression is of x alone)")
        allowed = ", ".join([*(f"{v}[i]" for v in self.names), *CONSTANTS])
        raise self.fail(n, f"unknown name '{n.id}' (allowed: {allowed})")

    def subscript(self, n: ast.Subscript) -> _Fn:
        if isinstance(n.value, ast.Name) and n.value.id not in self.names:
            return self.name(n.value)  # the unknown name, said as such
        if not isinstance(n.value, ast.Name):
            raise self.fail(n, f"only {' and '.join(self.names)} can be indexed")
        idx = n.slice
        if not (isinstance(idx, ast.Constant) and isinstance(idx.value, int)
                and not isinstance(idx.value, bool) and idx.value >= 0):
            raise self.fail(idx, "the index must be a whole number >= 0")
        var, i = n.value.id, int(idx.value)
        self.uses_u = self.uses_u or var == "u"

        def get(env: Env) -> float:
            v = env[var]
            if i >= len(v):
                raise IndexError(f"{var}[{i}] is out of range ({var} has {len(v)} values)")
            return float(v[i])
        return get

    def compare(self, n: ast.Compare) -> _Fn:
        ops = []
        for op in n.ops:
            if type(op) not in _COMPARE:
                raise self.fail(n, f"the comparison '{type(op).__name__}' is not allowed")
            ops.append(_COMPARE[type(op)])
        terms = [self.node(n.left), *(self.node(c) for c in n.comparators)]

        def cmp(env: Env) -> float:
            values = [t(env) for t in terms]
            return float(all(op(a, b) for op, a, b in zip(ops, values, values[1:])))
        return cmp

    def call(self, n: ast.Call) -> _Fn:
        if not isinstance(n.func, ast.Name) or n.func.id not in FUNCTIONS:
            what = ast.unparse(n.func)
            raise self.fail(n, f"unknown function '{what}' (allowed: {', '.join(FUNCTIONS)})")
        if n.keywords:
            raise self.fail(n, f"{n.func.id}() takes no keyword arguments")
        fn, args = FUNCTIONS[n.func.id], [self.node(a) for a in n.args]
        want = {"atan2": 2, "clip": 3, "min": -2, "max": -2}.get(n.func.id, 1)
        if (want > 0 and len(args) != want) or (want < 0 and len(args) < -want):
            count = f"{want}" if want > 0 else f"at least {-want}"
            raise self.fail(n, f"{n.func.id}() takes {count} argument(s), got {len(args)}")
        return lambda env: fn(*(a(env) for a in args))


__all__ = ["CONSTANTS", "Expression", "ExprError", "FUNCTIONS", "compile_expression"]
