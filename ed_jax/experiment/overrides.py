"""Dotted-path overrides for frozen dataclass configs (``--set model.latent_dim=64``).

Values are parsed with ``json.loads`` (numbers, booleans, null, lists) and fall
back to the raw string; they are then checked against the dataclass field's
annotated type. Nothing is ever evaluated as code.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing

from ed_jax.errors import InputError


def parse_value(text: str):
    """JSON value of ``text``, or ``text`` itself when it is not valid JSON."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_assignments(items) -> dict:
    """["a.b=1", "c=x"] → {"a.b": 1, "c": "x"}."""
    out = {}
    for item in items or ():
        key, sep, value = str(item).partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set expects key=value, got {item!r}")
        out[key.strip()] = parse_value(value.strip())
    return out


def _coerce(value, annotation, name: str):
    """``value`` converted to ``annotation`` or ValueError naming the field."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, name)
            except ValueError as e:
                errors.append(str(e))
        raise InputError(f"{name}={value!r} matches none of {annotation}: {errors}")
    if annotation is typing.Any:
        return value
    if annotation is bool:
        if isinstance(value, bool):
            return value
    elif annotation is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif annotation is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif annotation is str:
        if isinstance(value, str):
            return value
    elif origin is tuple:
        args = typing.get_args(annotation)
        if isinstance(value, list | tuple):
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_coerce(v, args[0], name) for v in value)
            if len(args) == len(value):
                return tuple(_coerce(v, a, name) for v, a in zip(value, args, strict=True))
    elif origin is dict or annotation is dict:
        if isinstance(value, dict):
            return value
    elif dataclasses.is_dataclass(annotation):
        if isinstance(value, dict):
            return (
                apply_overrides(annotation(), value, prefix=f"{name}.")
                if _default_constructible(annotation)
                else annotation(**value)
            )
    raise InputError(f"{name} must be {getattr(annotation, '__name__', annotation)}, got {value!r}")


def _default_constructible(cls) -> bool:
    return all(
        f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        for f in dataclasses.fields(cls)
    )


def apply_overrides(config, overrides: dict, *, prefix: str = ""):
    """A copy of the frozen dataclass ``config`` with dotted-path fields replaced.

    Args:
      config: a (nested) frozen dataclass.
      overrides: {"model.latent_dim": 64, "p_text": 0.1, ...}; values parsed or native.
      prefix: dotted path of ``config`` inside the outermost config (for messages).

    Raises:
      ValueError: unknown field (names the path and the valid fields) or wrong type.
    """
    grouped: dict[str, dict] = {}
    direct: dict[str, object] = {}
    for path, value in overrides.items():
        head, _, rest = path.partition(".")
        if rest:
            grouped.setdefault(head, {})[rest] = value
        else:
            direct[head] = value
    hints = typing.get_type_hints(type(config))
    fields = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for path in overrides:
        name = path.partition(".")[0]
        if name not in fields:
            raise InputError(
                f"unknown config key {prefix + path!r}: {type(config).__name__} has no field "
                f"{name!r}; "
                f"valid fields: {sorted(fields)}"
            )
    for name, value in direct.items():
        changes[name] = _coerce(value, hints[name], prefix + name)
    for name, sub in grouped.items():
        current = changes.get(name, getattr(config, name))
        if not dataclasses.is_dataclass(current):
            raise InputError(
                f"{prefix + name} is not a nested config; cannot set {list(sub)} inside it"
            )
        changes[name] = apply_overrides(current, sub, prefix=f"{prefix}{name}.")
    return dataclasses.replace(config, **changes)


def to_dict(config) -> dict:
    """JSON-ready dict of a nested dataclass config (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def from_dict(cls, data: dict, *, prefix: str = ""):
    """Rebuilds config class ``cls`` from :func:`to_dict` output (type-checked).

    Missing keys take the field's default (a setting added later defaults to the old
    behaviour); an unknown key is an error, never silently dropped: it is a typo or a setting
    this version does not have, and the run it describes could not be rebuilt faithfully.
    """
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise InputError(
            f"unknown config key(s) {[prefix + k for k in unknown]} for {cls.__name__} "
            "(a typo, or written by another version of ed_jax?)"
        )
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        annotation = hints[f.name]
        if dataclasses.is_dataclass(annotation) and isinstance(value, dict):
            kwargs[f.name] = from_dict(annotation, value, prefix=f"{prefix}{f.name}.")
        else:
            kwargs[f.name] = _coerce(value, annotation, prefix + f.name)
    return cls(**kwargs)
