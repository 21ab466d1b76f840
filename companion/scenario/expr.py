"""Safe motion expressions: tokenizer, recursive-descent parser, evaluator, derivative.

Owns the grammar of the expressions in `t` that scenario files use for moving targets
and obstacles (spec/scenario.md, "Motion"):

    expr    := term (('+' | '-') term)*
    term    := unary (('*' | '/') unary)*
    unary   := ('-' | '+') unary | power
    power   := primary ('**' unary)?          # right-associative, -2**2 == -(2**2)
    primary := NUMBER | 't' | 'pi' | FUNC '(' expr (',' expr)* ')' | '(' expr ')'
    FUNC    := sin cos tan sqrt exp abs min max   (min/max take 2 or more arguments)

Text is parsed into a small tree of tuples and never passed to `eval`/`compile`. The
tree evaluates vectorised over numpy arrays of `t` and has an exact symbolic derivative
d/dt (abs, min and max use the branch derivative: sign(x)·x', the derivative of the
selected argument). Errors give the expression and the 1-based column.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

FUNCTIONS: dict[str, tuple[int, int | None]] = {
    "sin": (1, 1), "cos": (1, 1), "tan": (1, 1), "sqrt": (1, 1), "exp": (1, 1),
    "abs": (1, 1), "min": (2, None), "max": (2, None),
}
# Bounds that keep parsing, evaluating and differentiating within Python's recursion limit.
MAX_TOKENS = 400
MAX_DEPTH = 50
# log and sign also appear in trees, but only in derivatives (never accepted from text).

# A node is ("num", value) | ("t",) | ("neg", a) | ("+"|"-"|"*"|"/"|"**", a, b)
#           | ("call", name, (args...)) | ("dsel", "min"|"max", args, d_args)
Node = tuple[Any, ...]

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z_0-9]*)"
    r"|(?P<op>\*\*|[-+*/(),]))"
)


class ExpressionError(ValueError):
    """An expression does not parse; `text` is the expression, `column` 1-based."""

    def __init__(self, text: str, column: int, message: str, hint: str = "") -> None:
        self.text = text
        self.column = column
        self.message = message
        extra = f" ({hint})" if hint else ""
        super().__init__(f"expression {text!r}: {message} at column {column}{extra}")


def tokenize(text: str) -> list[tuple[str, str, int]]:
    """Split `text` into (kind, value, column) tokens; kinds num, name, op, bad, end."""
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    while True:
        while pos < len(text) and text[pos].isspace():
            pos += 1
        if pos >= len(text):
            break
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            # reported by the parser when it reaches it, so errors come in reading order
            tokens.append(("bad", text[pos], pos + 1))
            pos += 1
            continue
        kind = m.lastgroup
        assert kind is not None
        tokens.append((kind, m.group(kind), m.start(kind) + 1))
        pos = m.end()
    tokens.append(("end", "", len(text) + 1))
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = tokenize(text)
        self.i = 0
        self.depth = 0
        if len(self.tokens) > MAX_TOKENS:
            raise ExpressionError(text, self.tokens[MAX_TOKENS][2],
                                  f"expression too long (more than {MAX_TOKENS} tokens)")

    def peek(self) -> tuple[str, str, int]:
        return self.tokens[self.i]

    def take(self) -> tuple[str, str, int]:
        tok = self.tokens[self.i]
        self.i += 1
        return tok

    def fail(self, tok: tuple[str, str, int], expected: str | None = None) -> ExpressionError:
        what = "end of expression" if tok[0] == "end" else repr(tok[1])
        hint = f"expected {expected}" if expected else ""
        return ExpressionError(self.text, tok[2], f"unexpected {what}", hint)

    def expect(self, value: str) -> None:
        tok = self.take()
        if tok[0] != "op" or tok[1] != value:
            raise self.fail(tok, repr(value))

    def parse(self) -> Node:
        if self.peek()[0] == "end":
            raise ExpressionError(self.text, 1, "empty expression")
        node = self.expr()
        tok = self.peek()
        if tok[0] != "end":
            raise self.fail(tok, "an operator or end of expression")
        return node

    def expr(self) -> Node:
        node = self.term()
        while self.peek()[0] == "op" and self.peek()[1] in "+-":
            op = self.take()[1]
            node = (op, node, self.term())
        return node

    def term(self) -> Node:
        node = self.unary()
        while self.peek()[0] == "op" and self.peek()[1] in ("*", "/"):
            op = self.take()[1]
            node = (op, node, self.unary())
        return node

    def unary(self) -> Node:
        # every nesting (parentheses, calls, unary signs, powers) passes through here
        tok = self.peek()
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise ExpressionError(self.text, tok[2], f"nested too deeply (limit {MAX_DEPTH})")
        try:
            if tok[0] == "op" and tok[1] in "+-":
                self.take()
                inner = self.unary()
                return ("neg", inner) if tok[1] == "-" else inner
            return self.power()
        finally:
            self.depth -= 1

    def power(self) -> Node:
        base = self.primary()
        if self.peek()[0] == "op" and self.peek()[1] == "**":
            self.take()
            return ("**", base, self.unary())
        return base

    def primary(self) -> Node:
        tok = self.take()
        kind, value, _col = tok
        if kind == "num":
            return ("num", float(value))
        if kind == "op" and value == "(":
            node = self.expr()
            self.expect(")")
            return node
        if kind == "name":
            if value == "t":
                return ("t",)
            if value == "pi":
                return ("num", math.pi)
            if value in FUNCTIONS:
                nxt = self.peek()
                if nxt[0] != "op" or nxt[1] != "(":
                    raise self.fail(nxt, f"'(' after {value!r}")
                self.take()
                args = [self.expr()]
                while self.peek()[0] == "op" and self.peek()[1] == ",":
                    self.take()
                    args.append(self.expr())
                close = self.peek()
                if close[0] != "op" or close[1] != ")":
                    raise self.fail(close, "',' or ')'")
                lo, hi = FUNCTIONS[value]
                if len(args) < lo or (hi is not None and len(args) > hi):
                    need = f"{lo}" if lo == hi else f"at least {lo}"
                    raise ExpressionError(
                        self.text, tok[2], f"{value}() takes {need} argument(s), got {len(args)}"
                    )
                self.take()
                return ("call", value, tuple(args))
        raise self.fail(tok, "a number, 't', 'pi', a function or '('")


def parse(text: str) -> Node:
    """Parse `text` into an expression tree; raise ExpressionError (with column)."""
    if not isinstance(text, str):
        raise ExpressionError(str(text), 1, "an expression must be a string")
    return _Parser(text).parse()


def uses_t(node: Node) -> bool:
    """True if the tree depends on t."""
    tag = node[0]
    if tag == "t":
        return True
    if tag == "num":
        return False
    if tag == "call":
        return any(uses_t(a) for a in node[2])
    return any(uses_t(a) for a in node[1:])


_UFUNC = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "sqrt": np.sqrt, "exp": np.exp,
    "abs": np.abs, "log": np.log, "sign": np.sign,
}


def evaluate(node: Node, t: float | np.ndarray) -> np.ndarray:
    """Evaluate the tree at times `t` (scalar or array); result has t's shape, float64.

    Floating-point trouble (sqrt of a negative, overflow) yields nan/inf, not a warning:
    the loader checks a motion is finite over the run.
    """
    t_arr = np.asarray(t, dtype=np.float64)
    with np.errstate(all="ignore"):
        out = _eval(node, t_arr)
    return np.broadcast_to(out, t_arr.shape).astype(np.float64, copy=True)


def _eval(node: Node, t: np.ndarray) -> np.ndarray:
    tag = node[0]
    if tag == "num":
        return np.asarray(node[1], dtype=np.float64)
    if tag == "t":
        return t
    if tag == "neg":
        return -_eval(node[1], t)
    if tag == "call":
        name, args = node[1], node[2]
        values = [_eval(a, t) for a in args]
        if name == "min":
            return np.minimum.reduce(np.broadcast_arrays(*values))
        if name == "max":
            return np.maximum.reduce(np.broadcast_arrays(*values))
        return _UFUNC[name](values[0])
    if tag == "dsel":  # derivative of min/max: derivative of the selected argument
        kind, args, dargs = node[1], node[2], node[3]
        both = np.broadcast_arrays(t, *[_eval(a, t) for a in args],
                                   *[_eval(d, t) for d in dargs])[1:]
        vals, dvals = np.stack(both[:len(args)]), np.stack(both[len(args):])
        idx = np.argmin(vals, axis=0) if kind == "min" else np.argmax(vals, axis=0)
        return np.take_along_axis(dvals, idx[None, ...], axis=0)[0]
    a, b = _eval(node[1], t), _eval(node[2], t)
    if tag == "+":
        return a + b
    if tag == "-":
        return a - b
    if tag == "*":
        return a * b
    if tag == "/":
        return a / b
    if tag == "**":
        return np.power(a, b)
    raise AssertionError(f"unknown node {tag!r}")


# --- symbolic derivative with light constant folding ------------------------------------

_ZERO: Node = ("num", 0.0)
_ONE: Node = ("num", 1.0)


def _is_num(n: Node, v: float | None = None) -> bool:
    return n[0] == "num" and (v is None or n[1] == v)


def _add(a: Node, b: Node) -> Node:
    if _is_num(a, 0.0):
        return b
    if _is_num(b, 0.0):
        return a
    if _is_num(a) and _is_num(b):
        return ("num", a[1] + b[1])
    return ("+", a, b)


def _sub(a: Node, b: Node) -> Node:
    if _is_num(b, 0.0):
        return a
    if _is_num(a, 0.0):
        return _neg(b)
    if _is_num(a) and _is_num(b):
        return ("num", a[1] - b[1])
    return ("-", a, b)


def _neg(a: Node) -> Node:
    if _is_num(a):
        return ("num", -a[1])
    if a[0] == "neg":
        return a[1]
    return ("neg", a)


def _mul(a: Node, b: Node) -> Node:
    if _is_num(a, 0.0) or _is_num(b, 0.0):
        return _ZERO
    if _is_num(a, 1.0):
        return b
    if _is_num(b, 1.0):
        return a
    if _is_num(a) and _is_num(b):
        return ("num", a[1] * b[1])
    return ("*", a, b)


def _div(a: Node, b: Node) -> Node:
    if _is_num(a, 0.0):
        return _ZERO
    if _is_num(b, 1.0):
        return a
    return ("/", a, b)


def _call(name: str, *args: Node) -> Node:
    return ("call", name, tuple(args))


def derivative(node: Node) -> Node:
    """Exact d/dt of the tree (a new tree, evaluable by `evaluate`)."""
    tag = node[0]
    if tag == "num":
        return _ZERO
    if tag == "t":
        return _ONE
    if tag == "neg":
        return _neg(derivative(node[1]))
    if tag in ("+", "-", "*", "/", "**"):
        a, b = node[1], node[2]
        da, db = derivative(a), derivative(b)
        if tag == "+":
            return _add(da, db)
        if tag == "-":
            return _sub(da, db)
        if tag == "*":
            return _add(_mul(da, b), _mul(a, db))
        if tag == "/":
            return _div(_sub(_mul(da, b), _mul(a, db)), ("**", b, ("num", 2.0)))
        # a ** b
        if not uses_t(b):
            if _is_num(da, 0.0):
                return _ZERO
            return _mul(_mul(b, ("**", a, _sub(b, _ONE))), da)
        # general case: a**b * (b' log a + b a'/a)
        return _mul(node, _add(_mul(db, _call("log", a)), _div(_mul(b, da), a)))
    if tag == "call":
        name, args = node[1], node[2]
        if name in ("min", "max"):
            dargs = tuple(derivative(x) for x in args)
            if all(_is_num(d, 0.0) for d in dargs):
                return _ZERO
            return ("dsel", name, args, dargs)
        x = args[0]
        dx = derivative(x)
        if _is_num(dx, 0.0):
            return _ZERO
        if name == "sin":
            return _mul(_call("cos", x), dx)
        if name == "cos":
            return _neg(_mul(_call("sin", x), dx))
        if name == "tan":
            return _div(dx, ("**", _call("cos", x), ("num", 2.0)))
        if name == "sqrt":
            return _div(dx, _mul(("num", 2.0), node))
        if name == "exp":
            return _mul(node, dx)
        if name == "abs":
            return _mul(_call("sign", x), dx)
        if name == "log":
            return _div(dx, x)
        if name == "sign":
            return _ZERO
    if tag == "dsel":
        # second derivatives are never needed; keep the branch rule consistent
        kind, args, dargs = node[1], node[2], node[3]
        return ("dsel", kind, args, tuple(derivative(d) for d in dargs))
    raise AssertionError(f"unknown node {tag!r}")
