"""A safe compiler for user model formulas.

Formulas arrive as untrusted strings such as ``"b1*(1-exp(-b2*x))"``. They are parsed with
``ast.parse(mode="eval")`` and walked with a whitelist; a sympy expression is built from the
nodes (never from the text) and value and first derivatives are compiled lazily with
``sympy.lambdify`` from that tree. Nothing the user writes reaches eval, exec, compile or
sympify.

Cost is bounded: constant sub-expressions are folded with float arithmetic (so ``9**9**9``
is never computed exactly); the tree is built unevaluated, with inert function classes, and
differentiated here by the chain rule on the shared tree, because sympy's automatic
simplification and assumption queries take tens of seconds on nested formulas; and the code
handed to lambdify has one assignment per distinct sub-expression.
"""

from __future__ import annotations

import ast
import keyword
import math
import unicodedata
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import sympy
from sympy.printing.numpy import NumPyPrinter

from engine.errors import ExpressionError, InvalidInput, Path

MAX_LENGTH = 2000
MAX_NESTING = 40
MAX_NODES = 400
MAX_AST_DEPTH = 60
MAX_NUMBER = 1e300
MAX_EXPONENT = 1000
_EXACT_INT = 2**53


class Function(NamedTuple):
    """An allowed function: inert sympy class, numpy equivalent (to fold constants), arity."""

    symbolic: type[sympy.Function]
    numeric: Callable[..., Any]
    arity: int


def _inert(name: str, nargs: int) -> type[sympy.Function]:
    """A sympy function class without automatic evaluation or assumption rules.

    sympy's own sin, log, ... query assumptions on their arguments when built, which takes
    seconds on nested formulas; these only know their partial derivatives."""

    def fdiff(self: sympy.Function, argindex: int = 1) -> sympy.Expr:
        return _PARTIALS[name](*self.args)[argindex - 1]

    return type(name, (sympy.Function,), {"nargs": nargs, "fdiff": fdiff,
                                          "__module__": __name__})


_NUMERIC: dict[str, tuple[Callable[..., Any], int]] = {
    "exp": (np.exp, 1), "log": (np.log, 1), "sqrt": (np.sqrt, 1), "sin": (np.sin, 1),
    "cos": (np.cos, 1), "tan": (np.tan, 1), "asin": (np.arcsin, 1), "acos": (np.arccos, 1),
    "atan": (np.arctan, 1), "atan2": (np.arctan2, 2), "sinh": (np.sinh, 1),
    "cosh": (np.cosh, 1), "tanh": (np.tanh, 1), "abs": (np.abs, 1),
    "sign": (np.sign, 1),  # internal: the derivative of abs
}
_F = {name: _inert(name, arity) for name, (_, arity) in _NUMERIC.items()}
ALLOWED_FUNCTIONS: dict[str, Function] = {
    name: Function(_F[name], numeric, arity)
    for name, (numeric, arity) in _NUMERIC.items() if name != "sign"
}
_NAMESPACE = {"sqrt": np.sqrt, "abs": np.abs, "sign": np.sign}  # printed as unknown functions


# -- unevaluated sympy construction ------------------------------------------------------
# Trees are built with evaluate=False (sympy's automatic simplification can take seconds or
# compute huge exact numbers); the s_* constructors fold numbers and drop 0 and 1 so that
# derivatives stay small.


def _num(value: float) -> sympy.Expr:
    """A sympy number for a float: Integer when exactly integral, nan/oo when not finite."""
    if math.isnan(value):
        return sympy.nan
    if math.isinf(value):
        return sympy.oo if value > 0 else -sympy.oo
    if value == int(value) and abs(value) <= _EXACT_INT:
        return sympy.Integer(int(value))
    return sympy.Float(value)


def _is(expr: sympy.Expr, value: float) -> bool:
    return bool(expr.is_Number) and float(expr) == value


def _is_const(expr: sympy.Expr) -> bool:
    """Constants are always folded to numbers, except a bare pi."""
    return bool(expr.is_Number) or expr is sympy.pi


def _fold(op: Callable[..., Any], *args: sympy.Expr) -> sympy.Expr:
    with np.errstate(all="ignore"):
        return _num(float(op(*(np.float64(float(a)) for a in args))))


def _add(a: sympy.Expr, b: sympy.Expr) -> sympy.Expr:
    if _is(a, 0):
        return b
    if _is(b, 0):
        return a
    if _is_const(a) and _is_const(b):
        return _fold(np.add, a, b)
    return sympy.Add(a, b, evaluate=False)


def _mul(a: sympy.Expr, b: sympy.Expr) -> sympy.Expr:
    if _is(a, 0) or _is(b, 0):
        return sympy.Integer(0)
    if _is(a, 1):
        return b
    if _is(b, 1):
        return a
    if _is_const(a) and _is_const(b):
        return _fold(np.multiply, a, b)
    if _is(a, -1) or _is(b, -1):
        return _neg(b if _is(a, -1) else a)
    return sympy.Mul(a, b, evaluate=False)


def _neg(a: sympy.Expr) -> sympy.Expr:
    if _is_const(a):
        return _fold(np.negative, a)
    if a.is_Mul and len(a.args) == 2 and _is(a.args[0], -1):
        return a.args[1]
    return sympy.Mul(sympy.Integer(-1), a, evaluate=False)


def _pow(a: sympy.Expr, b: sympy.Expr) -> sympy.Expr:
    if _is(b, 1):
        return a
    if _is(b, 0):
        return sympy.Integer(1)
    if _is_const(a) and _is_const(b):
        return _fold(np.power, a, b)
    return sympy.Pow(a, b, evaluate=False)


def _sub(a: sympy.Expr, b: sympy.Expr) -> sympy.Expr:
    return _add(a, _neg(b))


def _div(a: sympy.Expr, b: sympy.Expr) -> sympy.Expr:
    return _mul(a, _pow(b, sympy.Integer(-1)))


def _call(name: str, *args: sympy.Expr) -> sympy.Expr:
    if all(_is_const(a) for a in args):
        return _fold(_NUMERIC[name][0], *args)
    return _F[name](*args, evaluate=False)


_ONE = sympy.Integer(1)
_PARTIALS: dict[str, Callable[..., tuple[sympy.Expr, ...]]] = {
    "exp": lambda u: (_call("exp", u),),
    "log": lambda u: (_div(_ONE, u),),
    "sqrt": lambda u: (_div(sympy.Float(0.5), _call("sqrt", u)),),
    "sin": lambda u: (_call("cos", u),),
    "cos": lambda u: (_neg(_call("sin", u)),),
    "tan": lambda u: (_add(_ONE, _pow(_call("tan", u), sympy.Integer(2))),),
    "asin": lambda u: (_div(_ONE, _call("sqrt", _sub(_ONE, _pow(u, sympy.Integer(2))))),),
    "acos": lambda u: (_neg(_div(_ONE, _call("sqrt", _sub(_ONE, _pow(u, sympy.Integer(2)))))),),
    "atan": lambda u: (_div(_ONE, _add(_ONE, _pow(u, sympy.Integer(2)))),),
    "atan2": lambda y, x: (
        _div(x, _add(_pow(x, sympy.Integer(2)), _pow(y, sympy.Integer(2)))),
        _neg(_div(y, _add(_pow(x, sympy.Integer(2)), _pow(y, sympy.Integer(2))))),
    ),
    "sinh": lambda u: (_call("cosh", u),),
    "cosh": lambda u: (_call("sinh", u),),
    "tanh": lambda u: (_sub(_ONE, _pow(_call("tanh", u), sympy.Integer(2))),),
    "abs": lambda u: (_call("sign", u),),
    "sign": lambda u: (sympy.Integer(0),),
}


def _diff(expr: sympy.Expr, symbol: sympy.Symbol, memo: dict[sympy.Expr, sympy.Expr]
          ) -> sympy.Expr:
    """∂expr/∂symbol by the chain rule on the (shared) tree, memoised per sub-expression."""
    done = memo.get(expr)
    if done is not None:
        return done
    if expr == symbol:
        result: sympy.Expr = _ONE
    elif not expr.args:
        result = sympy.Integer(0)
    elif expr.is_Add:
        result = sympy.Integer(0)
        for arg in expr.args:
            result = _add(result, _diff(arg, symbol, memo))
    elif expr.is_Mul:
        result = sympy.Integer(0)
        for i, arg in enumerate(expr.args):
            term = _diff(arg, symbol, memo)
            for j, other in enumerate(expr.args):
                if j != i:
                    term = _mul(term, other)
            result = _add(result, term)
    elif expr.is_Pow:
        u, v = expr.args
        du, dv = _diff(u, symbol, memo), _diff(v, symbol, memo)
        if _is(dv, 0):
            result = _mul(_mul(v, _pow(u, _sub(v, _ONE))), du)
        elif _is(du, 0):
            result = _mul(_mul(expr, _call("log", u)), dv)
        else:
            result = _mul(expr, _add(_mul(dv, _call("log", u)), _div(_mul(v, du), u)))
    else:
        partials = _PARTIALS[type(expr).__name__](*expr.args)
        result = sympy.Integer(0)
        for arg, partial in zip(expr.args, partials, strict=True):
            result = _add(result, _mul(partial, _diff(arg, symbol, memo)))
    memo[expr] = result
    return result


class _Printer(NumPyPrinter):
    """NumPy printer that writes floats with repr (round-trip exact, not 15 digits)."""

    def _print_Float(self, expr: sympy.Float) -> str:
        return repr(float(expr))


def _compile(symbols: Sequence[sympy.Symbol], outputs: sympy.Expr | list[sympy.Expr]
             ) -> Callable[..., Any]:
    """lambdify our own tree, one assignment per distinct sub-expression (the tree is shared,
    so this is linear in its size; printing it nested would be quadratic)."""
    args = [sympy.Symbol(f"_a{i}") for i in range(len(symbols))]
    memo: dict[sympy.Expr, sympy.Expr] = dict(zip(symbols, args, strict=True))
    lines: list[tuple[sympy.Symbol, sympy.Expr]] = []

    def visit(expr: sympy.Expr) -> sympy.Expr:
        done = memo.get(expr)
        if done is not None:
            return done
        if not expr.args:
            return expr
        node = expr.func(*[visit(a) for a in expr.args], evaluate=False)
        temp = sympy.Symbol(f"_t{len(lines)}")
        lines.append((temp, node))
        memo[expr] = temp
        return temp

    reduced = [visit(e) for e in outputs] if isinstance(outputs, list) else visit(outputs)
    printer = _Printer({"fully_qualified_modules": False, "inline": True,
                        "allow_unknown_functions": True,
                        "user_functions": {k: k for k in _NAMESPACE}})
    return sympy.lambdify(args, reduced, modules=[_NAMESPACE, "numpy"], printer=printer,
                          dummify=False, cse=lambda _: (lines, reduced))

CONSTANTS: dict[str, sympy.Expr] = {"pi": sympy.pi}

_BINOPS: dict[type, str] = {
    ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**",
    ast.MatMult: "@", ast.Mod: "%", ast.FloorDiv: "//", ast.LShift: "<<", ast.RShift: ">>",
    ast.BitOr: "|", ast.BitXor: "^", ast.BitAnd: "&",
}
_FOLD: dict[type, Callable[[np.float64, np.float64], Any]] = {
    ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide,
    ast.Pow: np.power,
}
_FORBIDDEN: dict[type, str] = {
    ast.Attribute: "attribute access is", ast.Subscript: "subscripts are",
    ast.Lambda: "lambda expressions are", ast.ListComp: "comprehensions are",
    ast.SetComp: "comprehensions are", ast.DictComp: "comprehensions are",
    ast.GeneratorExp: "comprehensions are", ast.IfExp: "conditional expressions are",
    ast.Compare: "comparisons are", ast.BoolOp: "boolean operators are",
    ast.List: "lists are", ast.Tuple: "tuples are", ast.Dict: "dicts are", ast.Set: "sets are",
    ast.NamedExpr: "assignment expressions are", ast.JoinedStr: "f-strings are",
    ast.Starred: "starred arguments are", ast.Slice: "slices are", ast.Await: "await is",
    ast.Yield: "yield is", ast.YieldFrom: "yield is",
}


def validate_names(names: Sequence[str], *, path: Path = ()) -> tuple[str, ...]:
    """Check declared names (identifiers, no keywords, no leading '_', no function names,
    no duplicates) and return them as a tuple; raises ExpressionError at ``path``."""
    if isinstance(names, str):
        raise ExpressionError("names must be a list of strings, not one string", path=path)
    seen: set[str] = set()
    where = tuple(path)
    for name in names:
        if not isinstance(name, str) or not name.isidentifier():
            raise ExpressionError(f"declared name {name!r} is not an identifier", path=where,
                                  token=name)
        if keyword.iskeyword(name):
            raise ExpressionError(f"declared name {name!r} is a Python keyword", path=where,
                                  token=name)
        if name.startswith("_"):
            raise ExpressionError(f"declared name {name!r} must not start with '_'",
                                  path=where, token=name)
        if name in ALLOWED_FUNCTIONS:
            raise ExpressionError(f"declared name {name!r} clashes with a function name",
                                  path=where, token=name)
        if unicodedata.normalize("NFKC", name) != name:
            raise ExpressionError(f"declared name {name!r} is not in NFKC normal form",
                                  path=where, token=name)
        if name in seen:
            raise ExpressionError(f"name {name!r} is declared twice", path=where, token=name)
        seen.add(name)
    return tuple(names)


def _negate(expr: sympy.Expr) -> sympy.Expr:
    return sympy.Mul(sympy.Integer(-1), expr, evaluate=False)


class _Builder:
    """Builds a sympy expression from a whitelisted AST; constants are folded as floats."""

    def __init__(self, text: str, symbols: Mapping[str, sympy.Symbol], path: Path) -> None:
        self.text = text
        self.symbols = symbols
        self.path = path
        self.line_starts = [0]
        for i, ch in enumerate(text):
            if ch == "\n" or (ch == "\r" and text[i + 1 : i + 2] != "\n"):
                self.line_starts.append(i + 1)

    # -- positions and errors ------------------------------------------------------------
    def column(self, lineno: int, byte_col: int) -> int:
        """1-based character position in the whole text of an AST (line, byte column)."""
        start = self.line_starts[min(lineno, len(self.line_starts)) - 1]
        line = self.text[start:].split("\n", 1)[0]
        return start + len(line.encode()[:byte_col].decode(errors="ignore")) + 1

    def error(self, what: str, token: str | None, position: int | None) -> ExpressionError:
        where = f" at column {position}" if position is not None else ""
        detail = f"{what} ({token!r}{where})" if token is not None else f"{what}{where}"
        return ExpressionError(detail, path=self.path, token=token, position=position)

    def node_error(self, what: str, node: ast.AST, token: str | None = None) -> ExpressionError:
        if token is None:
            token = ast.get_source_segment(self.text, node) or type(node).__name__
            token = token if len(token) <= 40 else token[:37] + "..."
        return self.error(what, token, self.column(node.lineno, node.col_offset))

    def op_position(self, node: ast.BinOp, symbol: str) -> int:
        start = self.column(node.left.end_lineno, node.left.end_col_offset) - 1
        found = self.text.find(symbol, start)
        return found + 1 if found >= 0 else self.column(node.lineno, node.col_offset)

    # -- numbers -------------------------------------------------------------------------
    def number(self, value: float, node: ast.AST, token: str | None = None) -> sympy.Expr:
        """A checked sympy number for a folded constant."""
        if not math.isfinite(value):
            raise self.node_error("constant is not finite (undefined or overflowing)", node,
                                  token)
        if abs(value) > MAX_NUMBER:
            raise self.node_error(f"number out of range (|value| must be <= {MAX_NUMBER:g})",
                                  node, token)
        if value == int(value) and abs(value) <= _EXACT_INT:
            return sympy.Integer(int(value))
        return sympy.Float(value)

    def value(self, expr: sympy.Expr) -> float:
        return float(expr)

    # -- nodes ---------------------------------------------------------------------------
    def build(self, node: ast.AST) -> sympy.Expr:
        if isinstance(node, ast.BinOp):
            expr = self.binop(node)
        elif isinstance(node, ast.UnaryOp):
            expr = self.unaryop(node)
        elif isinstance(node, ast.Constant):
            expr = self.constant(node)
        elif isinstance(node, ast.Name):
            expr = self.name(node)
        elif isinstance(node, ast.Call):
            expr = self.call(node)
        elif isinstance(node, ast.Attribute):
            raise self.node_error("attribute access is not allowed", node, "." + node.attr)
        else:
            what = _FORBIDDEN.get(type(node), f"the construct {type(node).__name__} is")
            raise self.node_error(f"{what} not allowed", node)
        return expr

    def binop(self, node: ast.BinOp) -> sympy.Expr:
        symbol = _BINOPS.get(type(node.op), type(node.op).__name__)
        if type(node.op) not in _FOLD:
            hint = " (use ** for powers)" if symbol == "^" else ""
            raise self.error(f"operator {symbol!r} is not allowed{hint}", symbol,
                             self.op_position(node, symbol))
        left, right = self.build(node.left), self.build(node.right)
        left_const, right_const = _is_const(left), _is_const(right)
        if isinstance(node.op, ast.Pow) and right_const:
            exponent = self.value(right)
            if abs(exponent) > MAX_EXPONENT:
                raise self.error(f"exponent {exponent:g} is too large (|exponent| must be <= "
                                 f"{MAX_EXPONENT})", "**", self.op_position(node, "**"))
        if left_const and right_const:
            with np.errstate(all="ignore"):
                folded = _FOLD[type(node.op)](np.float64(self.value(left)),
                                              np.float64(self.value(right)))
            return self.number(float(folded), node)
        if isinstance(node.op, ast.Add):
            return sympy.Add(left, right, evaluate=False)
        if isinstance(node.op, ast.Sub):
            return sympy.Add(left, _negate(right), evaluate=False)
        if isinstance(node.op, ast.Mult):
            return sympy.Mul(left, right, evaluate=False)
        if isinstance(node.op, ast.Div):
            if right_const and self.value(right) == 0:
                raise self.error("division by zero", "/", self.op_position(node, "/"))
            return sympy.Mul(left, sympy.Pow(right, -1, evaluate=False), evaluate=False)
        return sympy.Pow(left, right, evaluate=False)

    def unaryop(self, node: ast.UnaryOp) -> sympy.Expr:
        if isinstance(node.op, ast.UAdd):
            return self.build(node.operand)
        if isinstance(node.op, ast.USub):
            operand = self.build(node.operand)
            if _is_const(operand):
                return self.number(-self.value(operand), node)
            return _negate(operand)
        symbol = "not" if isinstance(node.op, ast.Not) else "~"
        raise self.node_error(f"operator {symbol!r} is not allowed", node, symbol)

    def constant(self, node: ast.Constant) -> sympy.Expr:
        value = node.value
        if isinstance(value, bool):
            raise self.node_error("boolean values are not allowed", node)
        if isinstance(value, int):
            if abs(value) > MAX_NUMBER:
                raise self.node_error(
                    f"number out of range (|value| must be <= {MAX_NUMBER:g})", node)
            return self.number(float(value), node) if abs(value) > _EXACT_INT else (
                sympy.Integer(value))
        if isinstance(value, float):
            return self.number(value, node)
        if isinstance(value, complex):
            raise self.node_error("complex numbers are not allowed", node)
        if isinstance(value, str | bytes):
            raise self.node_error("strings are not allowed", node)
        raise self.node_error(f"the constant {value!r} is not allowed", node)

    def name(self, node: ast.Name) -> sympy.Expr:
        name = node.id
        if name in self.symbols:
            return self.symbols[name]
        if name in CONSTANTS:
            return CONSTANTS[name]
        if name in ALLOWED_FUNCTIONS:
            raise self.node_error(f"function {name!r} must be called, e.g. {name}(x)", node,
                                  name)
        declared = ", ".join(self.symbols) or "(none)"
        raise self.node_error(f"unknown name; declared names are: {declared}", node, name)

    def call(self, node: ast.Call) -> sympy.Expr:
        if not isinstance(node.func, ast.Name):
            if isinstance(node.func, ast.Attribute):
                raise self.node_error("attribute access is not allowed", node.func,
                                      "." + node.func.attr)
            raise self.node_error("only named functions can be called", node.func)
        name = node.func.id
        function = ALLOWED_FUNCTIONS.get(name)
        if function is None:
            what = "is not a function" if name in self.symbols else "unknown function"
            allowed = ", ".join(ALLOWED_FUNCTIONS)
            raise self.node_error(f"{what}; allowed functions are: {allowed}", node.func, name)
        if node.keywords:
            raise self.node_error("keyword arguments are not allowed", node.keywords[0])
        if len(node.args) != function.arity:
            plural = "" if function.arity == 1 else "s"
            raise self.node_error(f"{name} takes {function.arity} argument{plural}, got "
                                  f"{len(node.args)}", node, name)
        args = [self.build(arg) for arg in node.args]
        if all(_is_const(arg) for arg in args):
            with np.errstate(all="ignore"):
                folded = function.numeric(*(np.float64(self.value(a)) for a in args))
            return self.number(float(folded), node)
        return function.symbolic(*args, evaluate=False)


def _check_text(text: str, path: Path) -> None:
    """Limits checked before parsing: type, emptiness, length, bracket nesting."""
    if not isinstance(text, str):
        raise ExpressionError("the formula must be a string", path=path)
    if not text.strip():
        raise ExpressionError("the formula is empty", path=path, token="", position=1)
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"the formula is too long ({len(text)} characters, at most "
                              f"{MAX_LENGTH} allowed)", path=path, token=None,
                              position=MAX_LENGTH + 1)
    depth = 0
    for i, ch in enumerate(text):
        if ch in "([{":
            depth += 1
            if depth > MAX_NESTING:
                raise ExpressionError(f"brackets are nested too deeply (at most {MAX_NESTING} "
                                      f"levels) ({ch!r} at column {i + 1})", path=path,
                                      token=ch, position=i + 1)
        elif ch in ")]}":
            depth -= 1


def _parse(builder: _Builder) -> ast.expr:
    """ast.parse with errors turned into ExpressionError; then size and depth limits."""
    text, path = builder.text, builder.path
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        line = max(exc.lineno or 1, 1)
        start = builder.line_starts[min(line, len(builder.line_starts)) - 1]
        position = min(start + max(exc.offset or 1, 1), len(text) + 1)
        token = text[position - 1] if position <= len(text) else "end of formula"
        raise builder.error(f"syntax error: {exc.msg}", token, position) from None
    except (RecursionError, MemoryError, ValueError, OverflowError) as exc:
        raise ExpressionError(f"the formula cannot be parsed ({type(exc).__name__})",
                              path=path) from None
    count = sum(isinstance(n, ast.expr) for n in ast.walk(tree))
    if count > MAX_NODES:
        raise ExpressionError(f"the formula is too large ({count} elements, at most "
                              f"{MAX_NODES} allowed)", path=path)
    stack: list[tuple[ast.AST, int]] = [(tree.body, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_AST_DEPTH:
            raise builder.node_error(f"the formula is nested too deeply (at most "
                                     f"{MAX_AST_DEPTH} levels)", node)
        for child in ast.iter_child_nodes(node):
            stack.append((child, depth + 1 if isinstance(child, ast.expr) else depth))
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id.startswith("__"):
            raise builder.node_error("dunder names are not allowed", node, node.id)
    return tree.body


class SafeExpression:
    """A user formula over declared names, parsed safely; evaluates value and gradient.

    Raises ExpressionError(detail, path=path, token=..., position=<1-based column>) for any
    formula that is not allowed."""

    def __init__(self, text: str, names: Sequence[str], *, path: Path = ("model",)) -> None:
        self.path: Path = tuple(path)
        self.names: tuple[str, ...] = validate_names(names, path=self.path)
        _check_text(text, self.path)
        self.text: str = text
        self.symbols: dict[str, sympy.Symbol] = {n: sympy.Symbol(n) for n in self.names}
        builder = _Builder(text, self.symbols, self.path)
        self.expr: sympy.Expr = builder.build(_parse(builder))
        free = self.expr.free_symbols
        self.used_names: frozenset[str] = frozenset(n for n, s in self.symbols.items()
                                                    if s in free)
        self._args = tuple(n for n in self.names if n in self.used_names)
        self._value_fn: Callable[..., Any] | None = None
        self._derivatives: dict[str, sympy.Expr] = {}
        self._gradient_fns: dict[tuple[str, ...], Callable[..., Any]] = {}

    def __repr__(self) -> str:
        return f"SafeExpression({self.text!r}, names={self.names!r})"

    def derivative_expressions(self, wrt: Sequence[str]) -> list[sympy.Expr]:
        """Symbolic partial derivatives ∂expr/∂name for each name in wrt (declared names)."""
        out = []
        for name in wrt:
            if name not in self.symbols:
                raise InvalidInput(f"cannot differentiate with respect to undeclared name "
                                   f"{name!r}", path=self.path)
            if name not in self._derivatives:
                self._derivatives[name] = _diff(self.expr, self.symbols[name], {})
            out.append(self._derivatives[name])
        return out

    def _inputs(self, env: Mapping[str, Any]) -> tuple[list[np.ndarray], tuple[int, ...]]:
        """Values of the used names, and the common shape of all declared names in env."""
        arrays: dict[str, np.ndarray] = {}
        for name in self.names:
            if name not in env:
                if name in self.used_names:
                    raise InvalidInput(f"no value given for {name!r}", path=self.path)
                continue
            try:
                value = np.asarray(env[name], dtype=np.float64)
            except (TypeError, ValueError):
                raise InvalidInput(f"value of {name!r} is not numeric", path=self.path) from None
            if value.ndim > 1:
                raise InvalidInput(f"value of {name!r} must be a scalar or 1-D array",
                                   path=self.path)
            arrays[name] = value
        try:
            shape = np.broadcast_shapes(*(v.shape for v in arrays.values()))
        except ValueError:
            lengths = {n: len(v) for n, v in arrays.items() if v.ndim}
            raise InvalidInput(f"array lengths differ: {lengths}", path=self.path) from None
        return [arrays[n] for n in self._args], shape

    def evaluate(self, env: Mapping[str, np.ndarray | float]) -> np.ndarray:
        """Value of the formula (float64), broadcast to the common shape of the declared names
        given in env (scalars or 1-D arrays; every used name is required). inf/NaN (e.g. log
        of a negative number) are returned, not hidden."""
        values, shape = self._inputs(env)
        if self._value_fn is None:
            self._value_fn = _compile([self.symbols[n] for n in self._args], self.expr)
        with np.errstate(all="ignore"):
            result = self._value_fn(*values)
            return np.array(np.broadcast_to(np.asarray(result, dtype=np.float64), shape))

    def _gradient_function(self, key: tuple[str, ...]) -> Callable[..., Any]:
        function = self._gradient_fns.get(key)
        if function is None:
            exprs = self.derivative_expressions(key)
            function = _compile([self.symbols[n] for n in self._args], exprs)
            self._gradient_fns[key] = function
        return function

    def bound(self, fixed: Mapping[str, np.ndarray | float], free: Sequence[str], rows: int
              ) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]:
        """``value(x)`` (rows) and ``gradient(x)`` (rows×len(free), ∂/∂ the ``free`` names)
        of the formula with the ``free`` names taken from the vector x and the others from
        ``fixed``: ``evaluate``/``gradient`` with the inputs validated once and the compiled
        functions called directly (no per-call environment); the gradient in column-major
        order (each partial one contiguous column, as a least-squares factorisation reads it)."""
        free = tuple(free)
        values, _shape = self._inputs({**fixed, **{n: 0.0 for n in free}})
        position = {n: j for j, n in enumerate(free)}
        slots = [(position.get(n), v) for n, v in zip(self._args, values, strict=True)]
        if self._value_fn is None:
            self._value_fn = _compile([self.symbols[n] for n in self._args], self.expr)
        value_fn, gradient_fn = self._value_fn, self._gradient_function(free)

        inputs = [v for j, v in slots if j is None]

        def arguments(x: np.ndarray) -> list:
            x = np.asarray(x, dtype=np.float64)
            return [v if j is None else x[j] for j, v in slots]

        def value(x: np.ndarray) -> np.ndarray:
            with np.errstate(all="ignore"):
                result = value_fn(*arguments(x))
            if type(result) is np.ndarray and result.shape == (rows,) and \
                    result.dtype == np.float64 and result.base is None and \
                    not any(result is v for v in inputs):
                return result                 # a new array already: no copy
            out = np.empty(rows)
            out[...] = result
            return out

        def gradient(x: np.ndarray) -> np.ndarray:
            out = np.empty((rows, len(free)), order="F")    # columns contiguous: the QR's
            with np.errstate(all="ignore"):
                for j, column in enumerate(gradient_fn(*arguments(x))):
                    out[:, j] = column
            return out

        return value, gradient

    def gradient(self, wrt: Sequence[str], env: Mapping[str, np.ndarray | float]) -> np.ndarray:
        """Partials ∂expr/∂name for each (declared) name in wrt, shape (n, len(wrt)); n is the
        common length of the arrays in env (1 if all are scalars). Names that do not occur
        give zeros; constant partials are broadcast to n rows."""
        key = tuple(wrt)
        values, shape = self._inputs(env)
        function = self._gradient_function(key)
        rows = shape[0] if shape else 1
        out = np.empty((rows, len(key)), dtype=np.float64)
        with np.errstate(all="ignore"):
            for j, column in enumerate(function(*values)):
                out[:, j] = np.broadcast_to(np.asarray(column, dtype=np.float64), (rows,))
        return out
