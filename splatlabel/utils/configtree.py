"""Typed configuration trees: nested dataclasses read and written as dotted paths.

A tree's dataclasses are the one source of every default and of its help: a field's one-line
comment (and the comment lines that continue it) is its documentation. Values come from YAML or
JSON files (nested mappings) or command lines (text); both are checked against the field's type.
A field declared with ``metadata={DERIVED: "reason"}`` is set by code from other fields, so it is
neither listed nor settable.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import inspect
import textwrap
import tokenize
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from io import StringIO
from typing import Any

from splatlabel.errors import ConfigError

DERIVED = "derived"  # field metadata key: the field is computed from others (value: from what)
TRUE_WORDS = ("true", "yes", "on", "1")  # command-line spellings of a true bool
FALSE_WORDS = ("false", "no", "off", "0")  # ...and of a false one
NONE_WORDS = ("none", "null")  # command-line spellings of None for optional fields
LIST_SEPARATOR = ","  # command-line tuples: comma-separated items
NAME_MATCH_CUTOFF = 0.8  # difflib ratio for an unknown key's last name to count as a misspelt field


@dataclass(frozen=True)
class Leaf:
    """One settable value of a tree."""

    path: str  # dotted path from the root, e.g. "train.optim.steps"
    type: Any  # the field's resolved annotation
    value: Any  # its value in the tree it was read from (the default for a default tree)
    doc: str  # the field's comment


def is_tree(value: Any) -> bool:
    """Whether `value` is a dataclass instance (a node with fields), not a class."""
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Field name -> its comment in the class source: the comment on the field's lines and the
    comment-only lines right after it, joined. Empty where the source cannot be read."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    comments = {tok.start[0]: tok.string.lstrip("#").strip()
                for tok in tokenize.generate_tokens(StringIO(source).readline)
                if tok.type == tokenize.COMMENT}
    lines = source.splitlines()
    body = ast.parse(source).body[0].body
    docs = {}
    for node in body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            parts = [comments[n] for n in range(node.lineno, node.end_lineno + 1) if n in comments]
            line = node.end_lineno + 1
            while line in comments and lines[line - 1].lstrip().startswith("#"):
                parts.append(comments[line])
                line += 1
            docs[node.target.id] = " ".join(p for p in parts if p)
    return docs


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """Field name -> resolved annotation (string annotations evaluated in the class's module)."""
    return typing.get_type_hints(cls)


def settable_fields(tree: Any) -> Iterator[dataclasses.Field]:
    """The fields of a node a user may set: init fields not marked DERIVED."""
    for f in dataclasses.fields(tree):
        if f.init and DERIVED not in f.metadata:
            yield f


def leaves(tree: Any, prefix: str = "") -> list[Leaf]:
    """Every settable value of the tree, depth first in declaration order."""
    out = []
    docs, hints = field_docs(type(tree)), field_types(type(tree))
    for f in settable_fields(tree):
        value = getattr(tree, f.name)
        if is_tree(value):
            out.extend(leaves(value, f"{prefix}{f.name}."))
        else:
            out.append(Leaf(f"{prefix}{f.name}", hints[f.name], value, docs.get(f.name, "")))
    return out


def to_plain(value: Any) -> Any:
    """A tree as plain YAML/JSON values: nodes as mappings (settable fields only), tuples as
    lists."""
    if is_tree(value):
        return {f.name: to_plain(getattr(value, f.name)) for f in settable_fields(value)}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    return value


def flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings as dotted paths: {"a": {"b": 1}} -> {"a.b": 1}."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{path}."))
        else:
            out[path] = value
    return out


def with_values(tree: Any, values: Mapping[str, Any], prefix: str = "",
                root: Any = None) -> Any:
    """A copy of the tree with the dotted-path values set (each checked against its field's
    type; a group may be given whole, as an instance of its class); ConfigError names an
    unknown path and the nearest valid one of the whole tree (`root`, where `tree` is a group
    of it at `prefix`)."""
    root = tree if root is None else root
    grouped: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    names = {f.name: f for f in settable_fields(tree)}
    for path, value in flatten(values).items():
        head, _, rest = path.partition(".")
        if head not in names:
            raise unknown_path(root, f"{prefix}{path}")
        child = getattr(tree, head)
        if rest:
            if not is_tree(child):
                raise unknown_path(root, f"{prefix}{path}")
            grouped.setdefault(head, {})[rest] = value
        elif is_tree(child) and isinstance(value, type(child)):
            direct[head] = value  # a whole group, already typed
        elif is_tree(child):
            raise ConfigError(f"{prefix}{head} is a group of settings; set its fields "
                              f"({prefix}{head}.<name>), not the group")
        else:
            direct[head] = coerce(value, field_types(type(tree))[head], f"{prefix}{head}")
    for head, sub in grouped.items():  # on top of the group when it was also given whole
        direct[head] = with_values(direct.get(head, getattr(tree, head)), sub, f"{prefix}{head}.",
                                   root)
    return dataclasses.replace(tree, **direct) if direct else tree


def unknown_path(root: Any, wanted: str) -> ConfigError:
    """The error for a path the tree `root` does not have, naming its nearest valid one."""
    near = nearest_path(wanted, [leaf.path for leaf in leaves(root)])
    hint = f"; nearest valid key: {near}" if near else ""
    return ConfigError(f"unknown configuration key {wanted!r}{hint}")


def nearest_path(wanted: str, known: list[str]) -> str | None:
    """The dotted path (or --option) of `known` nearest `wanted`: by the last name first, so a
    field put in the wrong group finds its group, else by the whole path."""
    by_name: dict[str, list[str]] = {}
    for path in known:
        by_name.setdefault(last_name(path), []).append(path)
    names = difflib.get_close_matches(last_name(wanted), list(by_name), n=1,
                                      cutoff=NAME_MATCH_CUTOFF)
    candidates = by_name[names[0]] if names else known
    near = difflib.get_close_matches(wanted, candidates, n=1, cutoff=0.0)
    return near[0] if near else None


def last_name(path: str) -> str:
    """The field name a dotted path or --option ends with."""
    return path.rpartition(".")[2].lstrip("-")


def optional_inner(tp: Any) -> Any | None:
    """T for an annotation `T | None`, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def coerce(value: Any, tp: Any, path: str) -> Any:
    """`value` (from YAML/JSON or already typed) as the field type `tp`; ConfigError naming the
    path otherwise. Lists become tuples; ints are accepted for floats."""
    inner = optional_inner(tp)
    if inner is not None:
        return None if value is None else coerce(value, inner, path)
    origin = typing.get_origin(tp)
    if origin is tuple:
        return coerce_tuple(value, typing.get_args(tp), path)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is str:
        if isinstance(value, str):
            return value
    elif dataclasses.is_dataclass(tp) or tp is Any:
        return value
    raise ConfigError(f"{path} must be {type_name(tp)}, got {value!r}")


def coerce_tuple(value: Any, args: tuple, path: str) -> tuple:
    """A list or tuple value as a typed tuple (`tuple[T, ...]` or fixed length)."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{path} must be a list, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(coerce(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(f"{path} must have {len(args)} items, got {value!r}")
    pairs = enumerate(zip(value, args, strict=True))
    return tuple(coerce(v, a, f"{path}[{i}]") for i, (v, a) in pairs)


def parse_text(text: str, tp: Any, path: str) -> Any:
    """A command-line string as the field type `tp` (bools: true/false, tuples: comma lists,
    optional fields: none)."""
    inner = optional_inner(tp)
    if inner is not None:
        return None if text.strip().lower() in NONE_WORDS else parse_text(text, inner, path)
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        items = [p.strip() for p in text.split(LIST_SEPARATOR) if p.strip()]
        item_types = [args[0]] * len(items) if args[-1] is Ellipsis else list(args)
        if len(item_types) != len(items):
            raise ConfigError(f"{path} must have {len(args)} comma-separated items, got {text!r}")
        return tuple(parse_text(t, a, path) for t, a in zip(items, item_types, strict=True))
    word = text.strip().lower()
    if tp is bool:
        if word in TRUE_WORDS or word in FALSE_WORDS:
            return word in TRUE_WORDS
        raise ConfigError(f"{path} must be true or false, got {text!r}")
    try:
        return tp(text) if tp in (int, float, str) else text
    except ValueError:
        raise ConfigError(f"{path} must be {type_name(tp)}, got {text!r}") from None


def type_name(tp: Any) -> str:
    """A short readable name of an annotation, e.g. 'int | None', 'tuple[float, ...]'."""
    inner = optional_inner(tp)
    if inner is not None:
        return f"{type_name(inner)} | None"
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"tuple[{type_name(args[0])}, ...]"
        return f"tuple[{', '.join(type_name(a) for a in args)}]"
    return getattr(tp, "__name__", str(tp))
