"""The motion-expression grammar: refusals with positions, evaluation, exact derivative."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from companion.scenario import expr

REFUSED = [
    ("__import__('os')", 1, "'__import__'"),
    ("t.real", 2, "'.'"),
    ("lambda: 1", 1, "'lambda'"),
    ("[1]", 1, "'['"),
    ("1 if t else 2", 3, "'if'"),
    ("x + 1", 1, "'x'"),
    ("2 * e", 5, "'e'"),
    ("sin t", 5, "'t'"),
    ("min(t)", 1, "min() takes"),
    ("sin(t, 2)", 1, "sin() takes"),
    ("(t + 1", 7, "end of expression"),
    ("t +", 4, "end of expression"),
    ("", 1, "empty"),
    ("t ** ", 6, "end of expression"),
    ("t(2)", 2, "'('"),
    ("3 t", 3, "'t'"),
    ("t; 1", 2, "';'"),
    ("(" * 60 + "t" + ")" * 60, 51, "nested too deeply"),
    ("-" * 80 + "t", 51, "nested too deeply"),
    ("+".join(["t"] * 300), 401, "too long"),
]


@pytest.mark.parametrize(("text", "column", "fragment"), REFUSED)
def test_refused_with_position(text: str, column: int, fragment: str) -> None:
    with pytest.raises(expr.ExpressionError) as info:
        expr.parse(text)
    assert info.value.column == column
    assert fragment in str(info.value)
    assert repr(text) in str(info.value)
    assert f"column {column}" in str(info.value)


@pytest.mark.parametrize(("text", "t", "expected"), [
    ("2 ** 3 ** 2", 0.0, 512.0),              # right-associative
    ("-2 ** 2", 0.0, -4.0),                   # unary minus binds looser than **
    ("2 ** -1", 0.0, 0.5),
    ("1 - 2 - 3", 0.0, -4.0),                 # left-associative
    ("8 / 4 / 2", 0.0, 1.0),
    ("1000 + 20*t", 3.0, 1060.0),
    ("max(1, t, 3) + min(t, -t)", 2.0, 1.0),
    ("sqrt(abs(-t)) * pi", 4.0, 2 * math.pi),
    ("1.5e2 + .5", 0.0, 150.5),
    ("exp(0) + tan(0) + cos(0) - sin(0)", 0.0, 2.0),
])
def test_values(text: str, t: float, expected: float) -> None:
    assert_allclose(expr.evaluate(expr.parse(text), t), expected)


def test_long_but_allowed_expressions_evaluate() -> None:
    text = "*".join(["(1 + 0.001*t)"] * 40)          # 39 products: derivative stays shallow
    tree = expr.parse(text)
    assert_allclose(expr.evaluate(tree, 2.0), 1.002 ** 40)
    assert_allclose(expr.evaluate(expr.derivative(tree), 2.0), 40 * 0.001 * 1.002 ** 39)
    nested = "(" * 45 + "t" + ")" * 45
    assert_allclose(expr.evaluate(expr.parse(nested), 3.0), 3.0)


def test_vectorised_over_t() -> None:
    t = np.linspace(0, 10, 11)
    tree = expr.parse("800 + 300*sin(0.05*t)")
    assert_allclose(expr.evaluate(tree, t), 800 + 300 * np.sin(0.05 * t))
    assert expr.evaluate(expr.parse("3"), t).shape == t.shape


def test_branch_derivatives() -> None:
    t = np.array([-2.0, 2.0])
    assert_allclose(expr.evaluate(expr.derivative(expr.parse("abs(3*t)")), t), [-3.0, 3.0])
    assert_allclose(expr.evaluate(expr.derivative(expr.parse("min(2*t, t**2)")),
                                  np.array([-2.0, 0.5])), [2.0, 1.0])
    assert_allclose(expr.evaluate(expr.derivative(expr.parse("max(2*t, -t, 1)")), t),
                    [-1.0, 2.0])
    assert_allclose(expr.evaluate(expr.derivative(expr.parse("t ** t")), np.array([2.0])),
                    [4 * (math.log(2) + 1)])


# --- Hypothesis: generated trees rendered to text vs a reference evaluator --------------

_FUNCS = {"sin": math.sin, "cos": math.cos, "exp": math.exp, "abs": abs,
          "sqrt": math.sqrt, "tan": math.tan}


def _leaf() -> st.SearchStrategy:
    num = st.floats(-5, 5, allow_nan=False).map(lambda v: ("num", round(v, 3)))
    return st.one_of(num, st.just(("t",)), st.just(("pi",)))


def _extend(children: st.SearchStrategy) -> st.SearchStrategy:
    return st.one_of(
        st.tuples(st.sampled_from(["+", "-", "*", "/"]), children, children),
        st.tuples(st.just("**"), children, st.sampled_from([("num", 2.0), ("num", 3.0)])),
        st.tuples(st.just("neg"), children),
        st.tuples(st.just("fn"), st.sampled_from(sorted(_FUNCS)), children),
        st.tuples(st.just("mm"), st.sampled_from(["min", "max"]),
                  st.lists(children, min_size=2, max_size=3)),
    )


TREES = st.recursive(_leaf(), _extend, max_leaves=8)


def _render(n) -> str:
    tag = n[0]
    if tag == "num":
        return f"({n[1]!r})"
    if tag in ("t", "pi"):
        return tag
    if tag == "neg":
        return f"(-{_render(n[1])})"
    if tag == "fn":
        return f"{n[1]}({_render(n[2])})"
    if tag == "mm":
        return f"{n[1]}({', '.join(_render(a) for a in n[2])})"
    return f"({_render(n[1])} {tag} {_render(n[2])})"


def _ref(n, t: float) -> float:
    tag = n[0]
    if tag == "num":
        return n[1]
    if tag == "t":
        return t
    if tag == "pi":
        return math.pi
    if tag == "neg":
        return -_ref(n[1], t)
    if tag == "fn":
        return _FUNCS[n[1]](_ref(n[2], t))
    if tag == "mm":
        args = [_ref(a, t) for a in n[2]]
        if any(math.isnan(a) for a in args):  # numpy's minimum/maximum propagate NaN
            return math.nan
        return (min if n[1] == "min" else max)(args)
    a, b = _ref(n[1], t), _ref(n[2], t)
    if tag == "/" and not b:  # IEEE: x/0 is ±inf, 0/0 is NaN (was inf for 0/0 too)
        return math.nan if a == 0 or math.isnan(a) else math.copysign(math.inf, a) * (
            math.copysign(1.0, b))
    return {"+": a + b, "-": a - b, "*": a * b, "/": a / b if b else math.inf,
            "**": a ** b}[tag]


def _safe_ref(n, t: float) -> float | None:
    try:
        v = _ref(n, t)
    except (ValueError, OverflowError, ZeroDivisionError):
        return None
    return v if isinstance(v, float | int) and math.isfinite(v) and abs(v) < 1e12 else None


@settings(max_examples=100, deadline=None)
@given(TREES, st.floats(-3, 3, allow_nan=False))
@example(("mm", "min", [("t",), ("/", ("t",), ("num", 0.0))]), 0.0)  # 0/0 inside min
def test_matches_reference_evaluator(tree, t: float) -> None:
    want = _safe_ref(tree, t)
    assume(want is not None)
    got = float(expr.evaluate(expr.parse(_render(tree)), t))
    assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


# Smooth, bounded trees for the derivative check (no kinks, no poles).
def _smooth_extend(children: st.SearchStrategy) -> st.SearchStrategy:
    def fmt(parts):
        op, a, b = parts
        return f"({a} {op} {b})"
    return st.one_of(
        st.tuples(st.sampled_from(["+", "-", "*"]), children, children).map(fmt),
        children.map(lambda a: f"sin({a})"),
        children.map(lambda a: f"cos({a})"),
        children.map(lambda a: f"exp(sin({a}))"),
        children.map(lambda a: f"sqrt(2 + cos({a}))"),
        children.map(lambda a: f"({a}) / (3 + sin({a}))"),
        children.map(lambda a: f"({a}) ** 2"),
        children.map(lambda a: f"(-{a})"),
    )


SMOOTH = st.recursive(
    st.one_of(st.just("t"), st.floats(-2, 2).map(lambda v: f"({round(v, 2)!r})")),
    _smooth_extend, max_leaves=6)


@settings(max_examples=100, deadline=None)
@given(SMOOTH, st.floats(-2, 2, allow_nan=False))
def test_derivative_matches_central_difference(text: str, t: float) -> None:
    tree = expr.parse(text)
    h = 1e-5
    f = expr.evaluate(tree, np.array([t - h, t + h]))
    assume(np.all(np.abs(f) < 1e4))
    numeric = (f[1] - f[0]) / (2 * h)
    exact = float(expr.evaluate(expr.derivative(tree), t))
    assert exact == pytest.approx(numeric, rel=1e-4, abs=1e-4 * (1 + np.abs(f).max()))
