"""YAML text from users (problem files, system definitions in requests) to plain data, bounded.

One loader for every caller: PyYAML's safe loader (plain data only) with YAML 1.2's floats, so
``1e4``, ``1e-3`` and ``2E+1`` are numbers as people write them (YAML 1.1, PyYAML's default,
needs a dot: ``1.0e+4``), and with a bound on what aliases expand to: a 500-byte alias bomb
composes to a small graph, but everything that walks it (validation, messages) walks the
expansion, so the expansion is measured on the composed graph before anything is constructed.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

from .errors import ProblemError

MAX_EXPANDED_NODES = 100_000
"""A document may expand (aliases followed) to at most this many nodes."""

MAX_EXPANDED_CHARACTERS = 4_000_000
"""Its scalars, aliases followed, may hold at most this many characters in all."""

MAX_NUMBER_CHARACTERS = 400
"""A scalar that reads as a number may be at most this long (Python's int() is quadratic)."""

_FLOAT_TAG = 'tag:yaml.org,2002:float'
_INT_TAG = 'tag:yaml.org,2002:int'
# YAML 1.2's core schema float (1e4, -2.5E+1, .5, 1.), YAML 1.1's (1_000.0, 190:20:30.5) and
# the special values; ints are resolved before floats, so 10 stays an int.
_FLOAT = re.compile(r"""^(?:
    [-+]?(?:\.[0-9]+|[0-9][0-9_]*(?:\.[0-9_]*)?)(?:[eE][-+]?[0-9]+)?
   |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
   |[-+]?\.(?:inf|Inf|INF)
   |\.(?:nan|NaN|NAN))$""", re.X)


class UserYamlLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with YAML 1.2 floats."""


UserYamlLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != _FLOAT_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
UserYamlLoader.add_implicit_resolver(_FLOAT_TAG, _FLOAT, list('-+0123456789.'))


def _expanded_size(node: yaml.Node, memo: dict[int, tuple[int, int]], active: set[int],
                   where: str) -> tuple[int, int]:
    """(nodes, scalar characters) of ``node`` with every alias expanded; a cycle refuses."""
    key = id(node)
    if key in memo:
        return memo[key]
    if key in active:
        raise ProblemError(f'{where}: the YAML has a recursive alias (an anchor used inside '
                           f'itself)')
    if isinstance(node, yaml.ScalarNode):
        size = (1, len(node.value))
    else:
        active.add(key)
        children = (node.value if isinstance(node, yaml.SequenceNode)
                    else [item for pair in node.value for item in pair])
        nodes, chars = 1, 0
        for child in children:
            n, c = _expanded_size(child, memo, active, where)
            nodes, chars = nodes + n, chars + c
            if nodes > MAX_EXPANDED_NODES or chars > MAX_EXPANDED_CHARACTERS:
                break  # over a bound already: no need to walk the rest
        active.discard(key)
        size = (nodes, chars)
    memo[key] = size
    return size


def _check_numbers(node: yaml.Node, where: str) -> None:
    """Refuse numbers too long to convert quickly, before the constructor converts them."""
    stack, seen = [node], set()
    while stack:
        item = stack.pop()
        if id(item) in seen:
            continue
        seen.add(id(item))
        if isinstance(item, yaml.ScalarNode):
            if item.tag in (_INT_TAG, _FLOAT_TAG) and len(item.value) > MAX_NUMBER_CHARACTERS:
                raise ProblemError(
                    f'{where}: a number at line {item.start_mark.line + 1} has '
                    f'{len(item.value)} characters, over the limit of {MAX_NUMBER_CHARACTERS}')
        elif isinstance(item, yaml.SequenceNode):
            stack.extend(item.value)
        else:
            stack.extend(part for pair in item.value for part in pair)


def load_user_yaml(text: str, where: str) -> Any:
    """Plain data of one YAML document; :class:`ProblemError` (one line) for anything wrong.

    Bounded: aliases may expand to at most :data:`MAX_EXPANDED_NODES` nodes and
    :data:`MAX_EXPANDED_CHARACTERS` characters, numbers to :data:`MAX_NUMBER_CHARACTERS`.
    """
    loader = None
    try:
        loader = UserYamlLoader(text)
        node = loader.get_single_node()
        if node is None:
            return None
        nodes, chars = _expanded_size(node, {}, set(), where)
        if nodes > MAX_EXPANDED_NODES or chars > MAX_EXPANDED_CHARACTERS:
            raise ProblemError(
                f'{where}: the YAML expands (aliases followed) to more than '
                f'{MAX_EXPANDED_NODES} values or {MAX_EXPANDED_CHARACTERS} characters')
        _check_numbers(node, where)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        raise ProblemError(f'{where}: invalid YAML{at}') from None
    except RecursionError:
        raise ProblemError(f'{where}: the YAML is nested too deeply') from None
    finally:
        if loader is not None:
            loader.dispose()
