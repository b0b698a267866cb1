"""A safe evaluator for small time expressions in experiment files (e.g. ``"0.08*cos(0.2*t)"``).

The text is parsed with :mod:`ast` and only a whitelist is accepted: numbers, the variable names
given (``t`` by default), ``+ - * / **``, unary ``-``/``+``, calls of ``sin cos tan exp sqrt
abs`` and the constant ``pi``. It is compiled into nested closures; nothing is ever ``eval``-ed.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Sequence

Fn = Callable[[dict[str, float]], float]

_FUNCTIONS: dict[str, Callable[[float], float]] = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "exp": math.exp, "sqrt": math.sqrt,
    "abs": abs,
}
_CONSTANTS = {"pi": math.pi}
_BINARY: dict[type, Callable[[float, float], float]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a ** b,
}


class TimeExpression:
    """A compiled expression; call it with the variables' values, e.g. ``expr(t=1.5)``."""

    def __init__(self, text: str, fn: Fn, variables: tuple[str, ...]) -> None:
        self.text, self._fn, self.variables = text, fn, variables

    def __call__(self, **values: float) -> float:
        missing = [v for v in self.variables if v not in values]
        if missing:
            raise ValueError(f"expression '{self.text}' needs {', '.join(missing)}")
        try:
            out = float(self._fn(values))
        except (ArithmeticError, ValueError) as exc:
            raise ValueError(f"expression '{self.text}' failed at {values}: {exc}") from None
        if not math.isfinite(out):
            raise ValueError(f"expression '{self.text}' is not finite at {values}")
        return out

    def __repr__(self) -> str:
        return f"TimeExpression({self.text!r})"


def compile_expression(text: str | float | int,
                       variables: Sequence[str] = ("t",)) -> TimeExpression:
    """Compile ``text`` (or a plain number) into a ``TimeExpression``; ``ValueError`` if bad."""
    if isinstance(text, bool):
        raise ValueError("expected a number or an expression, got a boolean")
    if isinstance(text, int | float):
        value = float(text)
        if not math.isfinite(value):
            raise ValueError("expected a finite number")
        return TimeExpression(repr(value), lambda _v: value, tuple(variables))
    if not isinstance(text, str):
        raise ValueError(f"expected a number or an expression string, got {type(text).__name__}")
    src = text.strip()
    if not src:
        raise ValueError("empty expression")
    if len(src) > 500:
        raise ValueError("expression longer than 500 characters")
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"cannot parse expression '{src}': {exc.msg}") from None
    names = tuple(variables)
    fn = _compile(tree.body, src, names)
    return TimeExpression(src, fn, names)


def _compile(node: ast.AST, src: str, names: tuple[str, ...]) -> Fn:
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            raise ValueError(f"'{src}': only numbers are allowed as constants")
        value = float(node.value)
        return lambda _v: value
    if isinstance(node, ast.Name):
        if node.id in names:
            key = node.id
            return lambda v: float(v[key])
        if node.id in _CONSTANTS:
            const = _CONSTANTS[node.id]
            return lambda _v: const
        raise ValueError(f"'{src}': unknown name '{node.id}' "
                         f"(allowed: {', '.join(names + tuple(_CONSTANTS))})")
    if isinstance(node, ast.BinOp):
        op = _BINARY.get(type(node.op))
        if op is None:
            raise ValueError(f"'{src}': operator {type(node.op).__name__} is not allowed")
        left, right = _compile(node.left, src, names), _compile(node.right, src, names)
        return lambda v: op(left(v), right(v))
    if isinstance(node, ast.UnaryOp):
        operand = _compile(node.operand, src, names)
        if isinstance(node.op, ast.USub):
            return lambda v: -operand(v)
        if isinstance(node.op, ast.UAdd):
            return operand
        raise ValueError(f"'{src}': operator {type(node.op).__name__} is not allowed")
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in _FUNCTIONS:
            raise ValueError(f"'{src}': only calls of {', '.join(_FUNCTIONS)} are allowed")
        if node.keywords or len(node.args) != 1:
            raise ValueError(f"'{src}': {node.func.id}() takes exactly one argument")
        func = _FUNCTIONS[node.func.id]
        arg = _compile(node.args[0], src, names)
        return lambda v: func(arg(v))
    raise ValueError(f"'{src}': {type(node).__name__} is not allowed in an expression")
