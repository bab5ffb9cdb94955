"""Time-dependent inputs written as text (``"0.2*sin(1.2*t)"``), so that a system's
parameters stay JSON-serialisable and can be set from the command line.

Only arithmetic, ``t``, ``pi`` and a few elementary functions are accepted; the
expression is parsed, never passed to ``eval``.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable

import jax.numpy as jnp

_FUNCTIONS = {"sin": jnp.sin, "cos": jnp.cos, "exp": jnp.exp, "tanh": jnp.tanh,
              "sqrt": jnp.sqrt, "abs": jnp.abs}
_CONSTANTS = {"pi": jnp.pi}
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos}


MAX_LENGTH = 500  # characters of an expression
MAX_NODES = 200  # nodes of its syntax tree
MAX_EXPONENT = 64.0  # |b| of a constant exponent in a ** b
MAX_CONSTANT = 1e300

_FLOAT_FUNCTIONS = {"sin": math.sin, "cos": math.cos, "exp": math.exp, "tanh": math.tanh,
                    "sqrt": math.sqrt, "abs": abs}


def _fold(node, expr):
    """The float value of a sub-expression without ``t`` (``None`` if it has ``t``),
    computed in bounded float arithmetic: never Python's unbounded integers."""
    try:
        if isinstance(node, ast.Constant):
            value = float(node.value)
        elif isinstance(node, ast.Name):
            if node.id == "t":
                return None
            value = float(_CONSTANTS[node.id])
        elif isinstance(node, ast.UnaryOp):
            v = _fold(node.operand, expr)
            if v is None:
                return None
            value = _UNARY[type(node.op)](v)
        elif isinstance(node, ast.Call):
            v = _fold(node.args[0], expr)
            if v is None:
                return None
            value = float(_FLOAT_FUNCTIONS[node.func.id](v))
        else:
            a, b = _fold(node.left, expr), _fold(node.right, expr)
            if isinstance(node.op, ast.Pow) and b is not None and abs(b) > MAX_EXPONENT:
                raise ValueError(f"forcing: exponent {b:g} in {expr!r} is too large; "
                                 f"expected |exponent| ≤ {MAX_EXPONENT:g}")
            if a is None or b is None:
                return None
            value = float(_BINARY[type(node.op)](a, b))
    except (OverflowError, ZeroDivisionError, ValueError, TypeError) as err:
        if isinstance(err, ValueError) and str(err).startswith("forcing:"):
            raise
        raise ValueError(f"forcing: {ast.unparse(node)!r} in {expr!r} has no finite value "
                         f"({err})") from None
    if not math.isfinite(value) or abs(value) > MAX_CONSTANT:
        raise ValueError(f"forcing: {ast.unparse(node)!r} in {expr!r} is not a finite number "
                         f"below {MAX_CONSTANT:g}")
    return value


def parse_forcing(expr: str) -> Callable:
    """Compile ``expr`` (a function of ``t``) into ``f(t) -> scalar``.

    Bounded: at most ``MAX_LENGTH`` characters and ``MAX_NODES`` syntax nodes,
    float arithmetic only, constant exponents ``|b| ≤ MAX_EXPONENT`` and
    finite constants (``9**9**9`` is refused at once, not computed)."""
    if not isinstance(expr, str):
        raise ValueError(f"forcing must be an expression in t (text), got {type(expr).__name__}")
    if len(expr) > MAX_LENGTH:
        raise ValueError(f"forcing: the expression has {len(expr)} characters; expected at "
                         f"most {MAX_LENGTH}")
    try:
        tree = ast.parse(expr, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as err:
        raise ValueError(f"forcing: cannot parse {expr!r} as an expression in t") from err
    n_nodes = sum(1 for _ in ast.walk(tree))
    if n_nodes > MAX_NODES:
        raise ValueError(f"forcing: the expression has {n_nodes} terms; expected at most "
                         f"{MAX_NODES}")

    def check(node):
        if isinstance(node, ast.Expression):
            check(node.body)
        elif isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            check(node.left)
            check(node.right)
        elif isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            check(node.operand)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id in _FUNCTIONS and len(node.args) == 1 and not node.keywords:
            check(node.args[0])
        elif isinstance(node, ast.Name) and (node.id == "t" or node.id in _CONSTANTS):
            pass
        elif isinstance(node, ast.Constant) and isinstance(node.value, int | float) \
                and not isinstance(node.value, bool):
            pass
        else:
            raise ValueError(
                f"forcing: {ast.unparse(node)!r} is not allowed in {expr!r}; use numbers, t, pi,"
                f" + - * / ** and {', '.join(sorted(_FUNCTIONS))}"
            )

    check(tree)
    _fold(tree.body, expr)

    def evaluate(node, t):
        if isinstance(node, ast.Expression):
            return evaluate(node.body, t)
        if isinstance(node, ast.BinOp):
            return _BINARY[type(node.op)](evaluate(node.left, t), evaluate(node.right, t))
        if isinstance(node, ast.UnaryOp):
            return _UNARY[type(node.op)](evaluate(node.operand, t))
        if isinstance(node, ast.Call):
            return _FUNCTIONS[node.func.id](evaluate(node.args[0], t))
        if isinstance(node, ast.Name):
            return t if node.id == "t" else _CONSTANTS[node.id]
        return float(node.value)

    return lambda t: evaluate(tree, t) + 0.0 * t


def forcing_control(forcing, m: int = 1) -> Callable | None:
    """A default control ``u(t, x)`` from a forcing given as text or ``f(t)``."""
    if forcing is None:
        return None
    f = parse_forcing(forcing) if isinstance(forcing, str) else forcing
    return lambda t, x: jnp.broadcast_to(jnp.asarray(f(t), dtype=jnp.result_type(x)), (m,))


def forcing_text(forcing) -> str | None:
    """The forcing as recorded in a system's ``params``: the expression string
    as given (``None`` without one), else its ``repr``."""
    return forcing if forcing is None or isinstance(forcing, str) else repr(forcing)
