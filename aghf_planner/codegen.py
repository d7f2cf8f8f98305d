"""Compiling sympy expressions to numpy (and printing them as C) without letting a user's names
into the generated code.

``sympy.lambdify`` prints symbols by name into Python source that runs in numpy's (or math's)
namespace, and prints many functions and constants by their bare names (``arcsin(x)``, ``e``):
a state named ``arcsin`` would be called, a state named ``e`` would be read for Euler's number.
:func:`lambdify` renames every symbol to a generated identifier first (``__aghf_arg<i>``; user
names may not start with ``__``), so whatever a state, control or parameter is called, the
compiled code means the same. :func:`almost_everywhere` gives derivatives of ``abs``, ``sign``,
``min`` and ``max`` a value the generated code can compute (see its docstring).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import sympy
from sympy.printing.c import C99CodePrinter
from sympy.printing.numpy import NumPyPrinter

GENERATED_PREFIX = '__aghf_arg'


class _RenamingPrinter(NumPyPrinter):
    """numpy's code printer, printing each symbol under its generated name."""

    def __init__(self, names: dict[sympy.Symbol, str]):
        super().__init__({'fully_qualified_modules': False, 'inline': True,
                          'allow_unknown_functions': True, 'user_functions': {}})
        self._names = names

    def _print_Symbol(self, expr: sympy.Symbol) -> str:
        name = self._names.get(expr)
        return name if name is not None else super()._print_Symbol(expr)


class CPrinter(C99CodePrinter):
    """C99's printer (strict) for :mod:`aghf_planner.kernels`, each symbol under its name in
    ``names`` (a KeyError for any other), and for numpy's values: integers as doubles (a
    30-digit integer literal would overflow), the cube root as the power it is (``cbrt`` of a
    negative is real, numpy's power NaN), and min, max and sign keeping a NaN (the kernel's
    ``aghf_min``, ``aghf_max``, ``aghf_sign``)."""

    def __init__(self, names: dict[sympy.Symbol, str]):
        super().__init__()
        self._names = names

    def _print_Symbol(self, expr: sympy.Symbol) -> str:
        return self._names[expr]

    def _print_Integer(self, expr: sympy.Integer) -> str:
        return f'{int(expr)}.0'

    def _print_Pow(self, expr: sympy.Pow) -> str:
        if expr.exp == sympy.Rational(1, 3):
            return f'pow({self._print(expr.base)}, 1.0/3.0)'
        return super()._print_Pow(expr)

    def _print_Min(self, expr: sympy.Min) -> str:
        return _nested('aghf_min', [self._print(a) for a in expr.args])

    def _print_Max(self, expr: sympy.Max) -> str:
        return _nested('aghf_max', [self._print(a) for a in expr.args])

    def _print_sign(self, expr: sympy.sign) -> str:
        return f'aghf_sign({self._print(expr.args[0])})'


def _nested(function: str, args: list[str]) -> str:
    """``f(a, f(b, c))`` for a two-argument ``f`` of several arguments."""
    return args[0] if len(args) == 1 else f'{function}({args[0]}, {_nested(function, args[1:])})'


def _flat_symbols(args: Any) -> Iterable[sympy.Symbol]:
    if isinstance(args, sympy.Symbol):
        yield args
        return
    for arg in args:
        yield from _flat_symbols(arg)


def _flat(items: Any) -> Iterable[Any]:
    if isinstance(items, list):
        for item in items:
            yield from _flat(item)
    else:
        yield items


def _renamed(args: Any, generated: dict[sympy.Symbol, sympy.Symbol]) -> Any:
    if isinstance(args, sympy.Symbol):
        return generated[args]
    return [_renamed(arg, generated) for arg in args]


def lambdify(args: Sequence[Any], expressions: Any, *, modules: Any = 'numpy',
             cse: bool = False):
    """``sympy.lambdify(args, expressions)`` with every symbol printed under a generated name.

    ``args`` is a (nested) list of symbols as for lambdify; every free symbol of
    ``expressions`` (a list, or a Matrix: the function then returns nested lists) must be one
    of them. The returned function takes the same positional
    arguments and computes the same values, whatever the symbols are called. The expressions
    are not rebuilt (no re-evaluation): only the printed code changes.
    """
    symbols = list(dict.fromkeys(_flat_symbols(args)))
    names = {sym: f'{GENERATED_PREFIX}{i}' for i, sym in enumerate(symbols)}
    # A matrix goes as nested lists: lambdify puts the names of the symbols of an expression
    # that has .atoms (a Matrix does) into the generated code's namespace, shadowing functions.
    # (strict: numbers and sympy objects only; text is never parsed here)
    items = expressions.tolist() if isinstance(expressions, sympy.MatrixBase) else [
        sympy.sympify(e, strict=True) for e in expressions]
    free = set().union(*(sympy.sympify(e, strict=True).free_symbols for e in _flat(items)))
    if not free <= set(names):
        stray = ', '.join(sorted(map(str, free - set(names))))
        raise ValueError(f'expressions use symbols that are not arguments: {stray}')
    generated = {sym: sympy.Symbol(name) for sym, name in names.items()}
    return sympy.lambdify(_renamed(args, generated), items, modules=modules, cse=cse,
                          printer=_RenamingPrinter(names))


def _midpoint_step(*args: sympy.Expr) -> sympy.Expr:
    return (1 + sympy.sign(args[0])) / 2


def almost_everywhere(expr: sympy.Expr) -> sympy.Expr:
    """``expr`` with the distributions that derivatives of abs, sign, min and max bring replaced
    by their values away from the kink: ``DiracDelta`` by 0, ``Heaviside(x)`` by
    ``(1 + sign(x)) / 2`` (1/2 on the kink itself).

    So ``d|x|/dx = sign(x)``, ``d^2|x|/dx^2 = 0``, ``d sign(x)/dx = 0`` and
    ``d max(x, y)/dx = 1, 1/2, 0`` for ``x > y``, ``x = y``, ``x < y``: the derivative wherever
    it exists, and the middle of the subgradient where it does not. The flow sees each such
    function as the piecewise smooth function it is; a curve that sits on a kink converges as
    far as the one-sided derivatives allow.
    """
    if not isinstance(expr, sympy.Basic) or not expr.has(sympy.DiracDelta, sympy.Heaviside):
        return expr
    return expr.replace(sympy.DiracDelta, lambda *args: sympy.S.Zero).replace(
        sympy.Heaviside, _midpoint_step)


def not_differentiated(expr: sympy.Expr) -> sympy.Expr | None:
    """What sympy could not differentiate in a derived ``expr`` (the argument of a ``re``,
    ``im`` or unevaluated ``Derivative``: abs of an expression sympy cannot tell is real, such
    as ``abs(sqrt(x))``), or None when ``expr`` is closed."""
    if not isinstance(expr, sympy.Basic) or not expr.has(sympy.re, sympy.im, sympy.Derivative):
        return None
    for node in sympy.preorder_traversal(expr):
        if isinstance(node, (sympy.re, sympy.im)):
            return node.args[0]
        if isinstance(node, sympy.Derivative):
            inner = node.expr
            return inner.args[0] if isinstance(inner, (sympy.sign, sympy.Abs)) else inner
    return None

