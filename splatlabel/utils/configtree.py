"""Typed configuration trees: nested dataclasses read and written as dotted paths.

A tree's dataclasses are the one source of every default and of its help: a field's attribute
docstring (the string literal after it) is its documentation, which tyro shows in `--help`
(a config still documented by a trailing ``#`` comment shows that comment's first line). Values
come from YAML or JSON files (nested mappings, `with_values`) or command lines (text, `tree_cli`);
both are checked against the field's type, the command line with one set of spellings
(`parse_text`). A field declared with ``metadata={DERIVED: "reason"}`` is set by code from other
fields, so it is neither listed nor settable. Each config checks its own values with a method
``validate(where)`` whose errors name the dotted path (`require`).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

from splatlabel.errors import ConfigError

DERIVED = "derived"  # field metadata key: the field is computed from others (value: from what)
OWN_OPTION = "own_option"  # field metadata key: set by a command-line option of its own (value:
# which), so not listed among the tree's options; still read from and written to files
TRUE_WORDS = ("true", "yes", "on", "1")  # command-line spellings of a true bool
FALSE_WORDS = ("false", "no", "off", "0")  # ...and of a false one
NONE_WORDS = ("none", "null")  # command-line spellings of None for optional fields
LIST_SEPARATOR = ","  # command-line tuples: comma-separated items
NAME_MATCH_CUTOFF = 0.8  # difflib ratio for an unknown key's last name to count as a misspelt field
VALUE_NAME = "the value"  # what a command-line parse error calls its text (tyro names the option)

Tree = TypeVar("Tree")


@dataclass(frozen=True)
class Leaf:
    """One settable value of a tree."""

    path: str
    """Dotted path from the root, e.g. "train.optim.steps"."""
    type: Any
    """The field's resolved annotation."""
    value: Any
    """Its value in the tree it was read from (the default for a default tree)."""


def is_tree(value: Any) -> bool:
    """Whether `value` is a dataclass instance (a node with fields), not a class."""
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def config_path(where: str, name: str) -> str:
    """The dotted path of field `name` of the config at path `where` ("" = the root)."""
    return f"{where}.{name}" if where else name


def require(ok: bool, where: str, name: str, rule: str, value: Any) -> None:
    """Raise ConfigError "<where>.<name> <rule>, got <value>" unless `ok`: the check of one field
    of a config's `validate(where)`."""
    if not ok:
        raise ConfigError(f"{config_path(where, name)} {rule}, got {value!r}")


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
    hints = field_types(type(tree))
    for f in settable_fields(tree):
        value = getattr(tree, f.name)
        if is_tree(value):
            out.extend(leaves(value, f"{prefix}{f.name}."))
        else:
            out.append(Leaf(f"{prefix}{f.name}", hints[f.name], value))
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


def format_text(value: Any) -> str:
    """A value as the command-line text `parse_text` reads back (the defaults `--help` shows)."""
    if value is None:
        return NONE_WORDS[0]
    if isinstance(value, bool):
        return TRUE_WORDS[0] if value else FALSE_WORDS[0]
    if isinstance(value, (list, tuple)):
        return LIST_SEPARATOR.join(format_text(v) for v in value)
    return str(value)


def metavar(tp: Any) -> str:
    """How `--help` writes the text an annotation takes, e.g. 'INT', 'INT,...', 'STR|none'."""
    inner = optional_inner(tp)
    if inner is not None:
        return f"{metavar(inner)}|{NONE_WORDS[0]}"
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        items = [metavar(args[0]), "..."] if args[-1] is Ellipsis else [metavar(a) for a in args]
        return LIST_SEPARATOR.join(items)
    return type_name(tp).upper()


def tree_cli(default: Tree, args: Sequence[str], prog: str,
             description: str) -> tuple[Tree, list[str]]:
    """The tree `default` with the command line's `--<dotted.path> VALUE` options set, and the
    arguments that are none of its options. The options, their help (each field's docstring and
    its value in `default`) and `--help` are tyro's; every value is one argument that
    `parse_text` reads. ConfigError from a config's own checks passes through."""
    import tyro

    return tyro.cli(type(default), default=default, args=list(args), prog=prog,
                    description=description, use_underscores=True, return_unknown_args=True,
                    registry=tyro_registry(), config=(tyro.conf.FlagConversionOff,))


@functools.cache
def tyro_registry() -> Any:
    """tyro's rules for a tree: a leaf is one argument in `parse_text`'s spellings; a DERIVED
    field is neither shown nor settable (tyro passes its value in the default through)."""
    # tyro's own dataclass rule is wrapped to hide DERIVED fields; it is private, so pyproject
    # pins tyro's minor version
    import tyro
    from tyro.constructors import ConstructorRegistry
    from tyro.constructors._struct_spec_dataclass import dataclass_rule

    registry = ConstructorRegistry()

    @registry.primitive_rule
    def leaf_rule(info: Any) -> Any:
        return None if dataclasses.is_dataclass(info.type) else leaf_spec(info.type)

    @registry.struct_rule
    def tree_rule(info: Any) -> Any:
        spec = dataclass_rule(info)
        if spec is None:
            return None
        derived = {f.name for f in dataclasses.fields(info.type)
                   if DERIVED in f.metadata or OWN_OPTION in f.metadata}
        shown = tuple(dataclasses.replace(f, type=Annotated[f.type, tyro.conf.Suppress])
                      if f.name in derived else
                      dataclasses.replace(f, helptext=one_paragraph(f.helptext))
                      for f in spec.fields)
        return dataclasses.replace(spec, fields=shown)

    return registry


def one_paragraph(helptext: Any) -> Any:
    """A field's help (text, None, or tyro's callable that reads its docstring) as one
    paragraph: a docstring's lines wrap at the source's width, not where --help should break."""
    if callable(helptext):
        return lambda: one_paragraph(helptext())
    return None if helptext is None else " ".join(helptext.split())


def leaf_spec(tp: Any) -> Any:
    """tyro's constructor of a leaf of annotation `tp`: one argument, read by `parse_text`."""
    from tyro.constructors import PrimitiveConstructorSpec

    return PrimitiveConstructorSpec(
        nargs=1, metavar=metavar(tp),
        instance_from_str=lambda args: parse_argument(args[0], tp),
        is_instance=lambda value: is_value(value, tp),
        str_from_instance=lambda value: [format_text(value)])


def parse_argument(text: str, tp: Any) -> Any:
    """`parse_text` for tyro, which reports a ValueError naming the option."""
    try:
        return parse_text(text, tp, VALUE_NAME)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None


def is_value(value: Any, tp: Any) -> bool:
    """Whether `value` is a valid value of the annotation `tp`."""
    try:
        coerce(value, tp, VALUE_NAME)
    except ConfigError:
        return False
    return True
