"""Safe objective and constraint expressions over metric and parameter columns.

A search objective (or constraint) is either a stored column name (``resonance_margin``)
or a small arithmetic expression over such names, for instance::

    set1_cluster_gap_min / set1_clusters
    min(resonance_margin, 0.2) - 1e-3 * log(shroud_stiffness)
    0.8 - thickness_taper - width_taper

The text is parsed with :mod:`ast` and only a whitelist of node types is accepted:
numbers, names of known columns, ``+ - * / **``, unary ``-``/``+``, the functions
``abs min max log exp sqrt`` and comparisons (``< <= > >= == !=``, which give 1.0 or 0.0).
Nothing is ever passed to :func:`eval`: evaluation walks the checked tree with NumPy,
vectorised over the rows of a result table. Attribute access, subscripts, calls of
anything else, keywords, strings, lambdas, comprehensions and the like are rejected with
an :class:`ExpressionError` that says what was found and where.
"""

from __future__ import annotations

import ast
import difflib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from pipeline._arrays import FloatArray
from pipeline.errors import ExpressionError
from pipeline.metrics import LIST_SET_METRICS, metric_columns
from pipeline.model.parameters import PARAMETER_NAMES

MAX_LENGTH = 1000
"""Longest accepted expression text (characters)."""

MAX_NODES = 200
"""Most AST nodes in one expression (guards against pathological input)."""

LIST_COLUMNS = frozenset({"frequencies", "harmonics", "sets"})
TEXT_COLUMNS = frozenset({"basis"})


def _reduce(ufunc: np.ufunc) -> Callable[..., FloatArray]:
    def apply(*args: FloatArray) -> FloatArray:
        out = args[0]
        for a in args[1:]:
            out = ufunc(out, a)
        return np.asarray(out, dtype=np.float64)

    return apply


FUNCTIONS: Mapping[str, tuple[Callable[..., FloatArray], int, int | None]] = {
    "abs": (np.abs, 1, 1),
    "log": (np.log, 1, 1),
    "exp": (np.exp, 1, 1),
    "sqrt": (np.sqrt, 1, 1),
    "min": (_reduce(np.minimum), 2, None),
    "max": (_reduce(np.maximum), 2, None),
}
"""Allowed functions: name -> (implementation, least and most arguments)."""

_BINARY: Mapping[type[ast.operator], Callable[[FloatArray, FloatArray], FloatArray]] = {
    ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide,
    ast.Pow: np.power,
}
_UNARY: Mapping[type[ast.unaryop], Callable[[FloatArray], FloatArray]] = {
    ast.USub: np.negative, ast.UAdd: np.positive,
}
_COMPARE: Mapping[type[ast.cmpop], Callable[[FloatArray, FloatArray], npt.NDArray[np.bool_]]] = {
    ast.Lt: np.less, ast.LtE: np.less_equal, ast.Gt: np.greater, ast.GtE: np.greater_equal,
    ast.Eq: np.equal, ast.NotEq: np.not_equal,
}
_SYMBOL: Mapping[type[ast.AST], str] = {
    ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**", ast.Mod: "%",
    ast.FloorDiv: "//", ast.MatMult: "@", ast.BitAnd: "&", ast.BitOr: "|", ast.BitXor: "^",
    ast.LShift: "<<", ast.RShift: ">>", ast.Not: "not", ast.Invert: "~", ast.Is: "is",
    ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in",
}


def expression_names(n_sets: int = 3) -> frozenset[str]:
    """Names an expression may use: numeric parameter columns and scalar metric columns.

    Parameters
    ----------
    n_sets : sets stored (the ``set{s}_*`` columns exist for s = 1..n_sets)

    Returns
    -------
    frozenset of column names: every design parameter except ``basis``, the derived
    ``blades_per_packet``, and every metric column of
    :func:`pipeline.metrics.metric_columns` that holds one number per design (the list
    columns ``frequencies``, ``harmonics``, ``sets`` and ``set{s}_cluster_centres`` /
    ``_cluster_widths`` are excluded). Boolean metrics count as 1.0 / 0.0.
    """
    lists = LIST_COLUMNS | {f"set{s}_{x}" for s in range(1, n_sets + 1) for x in LIST_SET_METRICS}
    params = [p for p in PARAMETER_NAMES if p not in TEXT_COLUMNS]
    metrics = [c for c in metric_columns(n_sets) if c not in lists]
    return frozenset([*params, "blades_per_packet", *metrics])


@dataclass(frozen=True)
class Expression:
    """A checked expression; evaluate it with :meth:`evaluate`.

    Attributes
    ----------
    text : the source text
    names : the column names it reads, sorted
    """

    text: str
    names: tuple[str, ...]
    _tree: ast.Expression = field(repr=False, compare=False)

    @property
    def is_name(self) -> bool:
        """True when the expression is a bare column name."""
        return isinstance(self._tree.body, ast.Name)

    def evaluate(self, columns: Mapping[str, Any] | pd.DataFrame, size: int | None = None
                 ) -> FloatArray:
        """Value for every row.

        Parameters
        ----------
        columns : column name -> 1-D array (all of one length ``n``), e.g. a DataFrame;
            must hold every name in :attr:`names`. Booleans become 1.0 / 0.0, missing
            values (None) NaN.
        size : ``n``, needed only when the expression reads no column (a constant);
            default 1

        Returns
        -------
        float64 array of shape (n,). Undefined operations (log of a negative number, 0/0)
        give NaN or inf rather than an error; callers decide what a non-finite value means.

        Raises
        ------
        KeyError
            If a name is missing from ``columns``.
        """
        arrays = {name: _as_float(columns[name]) for name in self.names}
        sizes = {a.shape[0] for a in arrays.values()}
        if len(sizes) > 1:
            raise ValueError(f"columns of {self.text!r} differ in length")
        n = sizes.pop() if sizes else (1 if size is None else size)
        with np.errstate(all="ignore"):
            value = _Evaluator(arrays).visit(self._tree.body)
        out = np.asarray(value, dtype=np.float64)
        if out.ndim == 0:
            out = np.full(n, float(out))
        return out


def _as_float(values: npt.ArrayLike) -> FloatArray:
    arr = np.asarray(values)
    if arr.dtype == object:
        arr = np.array([np.nan if v is None else v for v in arr.tolist()], dtype=np.float64)
    return np.asarray(arr, dtype=np.float64).reshape(-1)


def parse_expression(text: object, allowed: Iterable[str]) -> Expression:
    """Parse and check an expression.

    Parameters
    ----------
    text : the expression (must be a non-empty string)
    allowed : the column names it may refer to (see :func:`expression_names`)

    Returns
    -------
    Expression

    Raises
    ------
    ExpressionError
        Not a string, empty, too long, a syntax error, a construct outside the whitelist
        (the message names it and its column), or an unknown name (with a suggestion).
    """
    if not isinstance(text, str):
        raise ExpressionError(repr(text), f"an expression must be a string, not "
                              f"{type(text).__name__}")
    if not text.strip():
        raise ExpressionError(text, "empty expression")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(text[:40] + "...", f"longer than {MAX_LENGTH} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(text, f"syntax error at column {exc.offset}: {exc.msg}") from None
    allowed_set = frozenset(allowed)
    checker = _Checker(text, allowed_set)
    checker.visit(tree.body)
    return Expression(text=text, names=tuple(sorted(checker.names)), _tree=tree)


class _Checker(ast.NodeVisitor):
    """Rejects every node outside the whitelist; collects the names."""

    def __init__(self, text: str, allowed: frozenset[str]):
        self.text = text
        self.allowed = allowed
        self.names: set[str] = set()
        self.count = 0

    def fail(self, node: ast.AST, what: str) -> ExpressionError:
        col = getattr(node, "col_offset", None)
        where = "" if col is None else f" at column {col + 1}"
        return ExpressionError(self.text, f"{what}{where} is not allowed (allowed: numbers, "
                               f"column names, + - * / **, unary -, comparisons, "
                               f"{', '.join(FUNCTIONS)})")

    def visit(self, node: ast.AST) -> None:
        self.count += 1
        if self.count > MAX_NODES:
            raise ExpressionError(self.text, f"more than {MAX_NODES} terms")
        super().visit(node)

    def generic_visit(self, node: ast.AST) -> None:
        raise self.fail(node, _describe(node))

    def visit_Constant(self, node: ast.Constant) -> None:
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(node, f"the constant {v!r}")
        if isinstance(v, int) and abs(v) > 10**308:
            raise self.fail(node, "an integer this large")

    def visit_Name(self, node: ast.Name) -> None:
        if node.id in FUNCTIONS:
            raise self.fail(node, f"the function name {node.id!r} without a call")
        if node.id not in self.allowed:
            close = difflib.get_close_matches(node.id, sorted(self.allowed), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ExpressionError(self.text, f"unknown name {node.id!r}{hint}; known: "
                                  + ", ".join(sorted(self.allowed)))
        self.names.add(node.id)

    def visit_BinOp(self, node: ast.BinOp) -> None:
        if type(node.op) not in _BINARY:
            raise self.fail(node, f"the operator {_SYMBOL.get(type(node.op), '?')!r}")
        self.visit(node.left)
        self.visit(node.right)

    def visit_UnaryOp(self, node: ast.UnaryOp) -> None:
        if type(node.op) not in _UNARY:
            raise self.fail(node, f"the operator {_SYMBOL.get(type(node.op), '?')!r}")
        self.visit(node.operand)

    def visit_Compare(self, node: ast.Compare) -> None:
        for op in node.ops:
            if type(op) not in _COMPARE:
                raise self.fail(node, f"the comparison {_SYMBOL.get(type(op), '?')!r}")
        self.visit(node.left)
        for c in node.comparators:
            self.visit(c)

    def visit_Call(self, node: ast.Call) -> None:
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            what = (f"a call of {node.func.id!r}" if isinstance(node.func, ast.Name)
                    else "a call of " + _describe(node.func))
            raise self.fail(node, what)
        if node.keywords:
            raise self.fail(node, "a keyword argument")
        _, least, most = FUNCTIONS[node.func.id]
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail(node, "a starred argument")
        n = len(node.args)
        if n < least or (most is not None and n > most):
            want = str(least) if most == least else f"at least {least}"
            raise ExpressionError(self.text, f"{node.func.id}() takes {want} argument"
                                  f"{'s' if want != '1' else ''}, got {n}")
        for a in node.args:
            self.visit(a)


def _describe(node: ast.AST) -> str:
    kinds = {
        ast.Attribute: "attribute access", ast.Subscript: "indexing", ast.Lambda: "a lambda",
        ast.IfExp: "a conditional expression", ast.BoolOp: "and/or", ast.List: "a list",
        ast.Tuple: "a tuple", ast.Dict: "a dict", ast.Set: "a set",
        ast.ListComp: "a comprehension", ast.GeneratorExp: "a generator",
        ast.DictComp: "a comprehension", ast.SetComp: "a comprehension",
        ast.NamedExpr: "an assignment", ast.JoinedStr: "an f-string", ast.Await: "await",
        ast.Yield: "yield", ast.Starred: "a starred expression", ast.Slice: "a slice",
    }
    return kinds.get(type(node), f"a {type(node).__name__} node")


class _Evaluator:
    """Evaluates a checked tree on float arrays."""

    def __init__(self, arrays: Mapping[str, FloatArray]):
        self.arrays = arrays

    def visit(self, node: ast.expr) -> FloatArray | float:
        if isinstance(node, ast.Constant):
            assert isinstance(node.value, (int, float))
            return float(node.value)
        if isinstance(node, ast.Name):
            return self.arrays[node.id]
        if isinstance(node, ast.BinOp):
            left, right = self.visit(node.left), self.visit(node.right)
            return _BINARY[type(node.op)](np.asarray(left), np.asarray(right))
        if isinstance(node, ast.UnaryOp):
            return _UNARY[type(node.op)](np.asarray(self.visit(node.operand)))
        if isinstance(node, ast.Compare):
            result: npt.NDArray[np.bool_] | bool = True
            left = self.visit(node.left)
            for op, comp in zip(node.ops, node.comparators, strict=True):
                right = self.visit(comp)
                result = np.logical_and(result, _COMPARE[type(op)](np.asarray(left),
                                                                  np.asarray(right)))
                left = right
            return np.asarray(result, dtype=np.float64)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            fn = FUNCTIONS[node.func.id][0]
            return fn(*[np.asarray(self.visit(a), dtype=np.float64) for a in node.args])
        raise AssertionError(f"unchecked node {type(node).__name__}")  # pragma: no cover

