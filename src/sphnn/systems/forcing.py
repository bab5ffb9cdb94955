"""Time-dependent inputs written as text (``"0.2*sin(1.2*t)"``), so that a system's
parameters stay JSON-serialisable and can be set from the command line.

Only arithmetic, ``t``, ``pi`` and a few elementary functions are accepted; the
expression is parsed, never passed to ``eval``.
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable

import jax.numpy as jnp

_FUNCTIONS = {"sin": jnp.sin, "cos": jnp.cos, "exp": jnp.exp, "tanh": jnp.tanh,
              "sqrt": jnp.sqrt, "abs": jnp.abs}
_CONSTANTS = {"pi": jnp.pi}
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos}


def parse_forcing(expr: str) -> Callable:
    """Compile ``expr`` (a function of ``t``) into ``f(t) -> scalar``."""
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError as err:
        raise ValueError(f"forcing: cannot parse {expr!r} as an expression in t") from err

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
        elif isinstance(node, ast.Constant) and isinstance(node.value, int | float):
            pass
        else:
            raise ValueError(
                f"forcing: {ast.unparse(node)!r} is not allowed in {expr!r}; use numbers, t, pi,"
                f" + - * / ** and {', '.join(sorted(_FUNCTIONS))}"
            )

    check(tree)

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
        return node.value

    return lambda t: evaluate(tree, t) + 0.0 * t


def forcing_control(forcing, m: int = 1) -> Callable | None:
    """A default control ``u(t, x)`` from a forcing given as text or ``f(t)``."""
    if forcing is None:
        return None
    f = parse_forcing(forcing) if isinstance(forcing, str) else forcing
    return lambda t, x: jnp.broadcast_to(jnp.asarray(f(t), dtype=jnp.result_type(x)), (m,))
