"""
Parsing and checking of training configuration: ``k:v`` command-line values, YAML experiment files and
hyperparameter types, with errors that name the problem and the valid choices before any training starts.
"""

from __future__ import annotations

import ast
import difflib
import inspect
import re
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any

import yaml


class ConfigError(ValueError):
    """A bad flag value, config file or hyperparameter (raised before training starts)."""


def suggest(name: str, choices: Iterable[str], what: str) -> str:
    """
    :param name: the unknown value
    :param choices: the valid values
    :param what: what the value names ("env id", "algo", ...)
    :return: a message naming the unknown value, the closest matches and all choices
    """
    choices = sorted(set(choices))
    close = difflib.get_close_matches(name, choices, n=3, cutoff=0.5)
    hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return f"Unknown {what} {name!r}.{hint} Valid choices: {', '.join(choices)}"


# names allowed as `dict(...)` calls in a value: rl-zoo writes policy_kwargs as "dict(net_arch=[64, 64])"
_ALLOWED_CALLS = {"dict": dict, "list": list, "tuple": tuple}
_BARE_STRING = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-/]*$")


def _literal(node: ast.AST, text: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, (ast.List, ast.Tuple, ast.Set)):
        items = [_literal(e, text) for e in node.elts]
        return {ast.List: list, ast.Tuple: tuple, ast.Set: set}[type(node)](items)
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            raise ConfigError(f"'**' unpacking is not allowed in a value: {text!r}")
        return {_literal(k, text): _literal(v, text) for k, v in zip(node.keys, node.values, strict=True)}
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        operand = _literal(node.operand, text)
        if isinstance(operand, (int, float)) and not isinstance(operand, bool):
            return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _ALLOWED_CALLS:
        if any(kw.arg is None for kw in node.keywords) or any(isinstance(a, ast.Starred) for a in node.args):
            raise ConfigError(f"'*' / '**' unpacking is not allowed in a value: {text!r}")
        args = [_literal(a, text) for a in node.args]
        kwargs = {kw.arg: _literal(kw.value, text) for kw in node.keywords}
        return _ALLOWED_CALLS[node.func.id](*args, **kwargs)
    raise ConfigError(
        f"Cannot parse value {text!r}: only Python literals (numbers, strings, True/False/None, lists, tuples, "
        "dicts) and dict(...) calls are allowed; nothing is evaluated"
    )


def parse_value(text: str) -> Any:
    """
    Parse one value of a ``key:value`` pair safely: Python literals via :mod:`ast` (never ``eval``), plus
    ``dict(a=1)`` calls (rl-zoo's habit for ``policy_kwargs``); a bare word such as ``dpmm`` is a string.

    :param text: the value as typed
    :return: the parsed value
    """
    text = text.strip()
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError:
        tree = None
    if tree is not None and not isinstance(tree.body, ast.Name):
        return _literal(tree.body, text)
    if _BARE_STRING.match(text):
        return text
    raise ConfigError(f"Cannot parse value {text!r}; quote strings, e.g. key:\"'{text}'\"")


def parse_key_values(pairs: list[str] | None, flag: str) -> dict[str, Any]:
    """
    :param pairs: ``["key:value", ...]`` as given on the command line
    :param flag: the flag name, for messages
    :return: the parsed dict
    """
    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition(":")
        if not sep or not key:
            raise ConfigError(f"{flag} expects key:value pairs, got {pair!r} (e.g. {flag} learning_rate:0.001)")
        out[key.strip()] = parse_value(value)
    return out


def load_yaml(path: str) -> dict[str, Any]:
    """
    :param path: a YAML experiment file
    :return: its top-level mapping
    """
    try:
        with open(path) as file:
            data = yaml.safe_load(file)
    except FileNotFoundError:
        raise ConfigError(f"Config file {path!r} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"Config file {path!r} is a directory, not a YAML file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"Config file {path!r} cannot be read: {err}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"Config file {path!r} is not valid YAML: {err}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"Config file {path!r} must hold a mapping of keys to values, got {type(data).__name__}")
    return data


# -- hyperparameter type checks ------------------------------------------------------------------------

_SIMPLE = {int, float, bool, str, dict, list, tuple, type(None)}


_NAMES: dict[str, type] = {t.__name__: t for t in _SIMPLE if t is not type(None)} | {"None": type(None)}


def _split_top_level(text: str) -> list[str]:
    parts, depth, current = [], 0, ""
    for char in text:
        depth += char == "["
        depth -= char == "]"
        if char == "|" and depth == 0:
            parts.append(current.strip())
            current = ""
        else:
            current += char
    return [*parts, current.strip()]


def _allowed_from_string(annotation: str) -> set[type] | None:
    """Same as :func:`_allowed_types` for a postponed (``from __future__ import annotations``) annotation string."""
    allowed: set[type] = set()
    for part in _split_top_level(annotation):
        head = part.split("[", 1)[0].strip()
        if head in ("Any", "Literal"):
            return None
        if head in _NAMES:
            allowed.add(_NAMES[head])
    return allowed or None


def _allowed_types(annotation: Any) -> set[type] | None:
    """The plain Python types an annotation admits; None when it admits something we cannot check."""
    if annotation is inspect.Parameter.empty or annotation is Any:
        return None
    if isinstance(annotation, str):
        return _allowed_from_string(annotation)
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        allowed: set[type] = set()
        for arg in typing.get_args(annotation):
            sub = _allowed_types(arg)
            if sub is not None:
                allowed |= sub
        return allowed or None
    if origin is not None:
        annotation = origin
    if annotation in _SIMPLE:
        return {annotation}
    if annotation is type(None) or annotation is None:
        return {type(None)}
    if annotation is Callable or getattr(annotation, "__module__", "") == "collections.abc":
        return set()  # a callable: not expressible in a config, but not an error to leave out
    return None


def _literal_choices(annotation: Any) -> tuple[Any, ...] | None:
    """The values of a ``Literal[...]`` annotation (plain or postponed), else None."""
    if typing.get_origin(annotation) is typing.Literal:
        return typing.get_args(annotation)
    if isinstance(annotation, str) and annotation.startswith("Literal[") and annotation.endswith("]"):
        try:
            values = ast.literal_eval("(" + annotation[len("Literal[") : -1] + ",)")
        except (ValueError, SyntaxError):
            return None
        return tuple(values)
    return None


def check_type(name: str, value: Any, annotation: Any, source: str) -> Any:
    """
    Check (and lightly coerce: int -> float, list -> tuple) a hyperparameter against its annotation.

    :param name: the hyperparameter
    :param value: its value
    :param annotation: the constructor's annotation of it
    :param source: where the value came from, for the message
    :return: the value, coerced where the annotation asks for it
    """
    choices = _literal_choices(annotation)
    if choices is not None:
        if value not in choices:
            raise ConfigError(
                f"Hyperparameter {name!r} got {value!r} ({source}); valid choices: {', '.join(map(repr, choices))}"
            )
        return value
    allowed = _allowed_types(annotation)
    if allowed is None or not allowed:
        return value
    if isinstance(value, bool):
        if bool in allowed:
            return value
    elif type(value) in allowed:
        return value
    elif isinstance(value, int) and float in allowed:
        return float(value)
    elif isinstance(value, list) and tuple in allowed:
        return tuple(value)
    names = " | ".join(sorted(t.__name__ if t is not type(None) else "None" for t in allowed))
    raise ConfigError(f"Hyperparameter {name!r} must be {names}, got {type(value).__name__} {value!r} ({source})")


def constructor_parameters(cls: type) -> dict[str, inspect.Parameter]:
    """The keyword parameters of ``cls.__init__`` (without self, policy, env and private ones)."""
    params = inspect.signature(cls.__init__).parameters
    return {k: p for k, p in params.items() if k not in ("self", "policy", "env") and not k.startswith("_")}
