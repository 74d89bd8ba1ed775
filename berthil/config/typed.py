"""Strict conversion of plain YAML data into frozen, typed dataclasses.

The schema is a tree of frozen dataclasses. Each field's type says what is
allowed (``float``, ``int``, ``bool``, ``str``, ``Literal[...]``, fixed-length
``tuple[float, float, float]``, variable ``tuple[int, ...]``, ``X | None``,
``dict[str, Dataclass]`` and nested dataclasses); ``field(metadata=bounds(...))``
adds a numeric range. There are no defaults in the schema: the defaults live
in ``config/default.yaml``, so a value that is missing is an error.

Every error is a :class:`~berthil.errors.ConfigError` that names the source
file the value came from, the key path (``controller.reference.stiffness_n_per_m[1]``)
and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

from berthil.errors import ConfigError

T = TypeVar("T")

#: Function telling which source (file name or ``--set``) set a key path.
SourceOf = Callable[[str], str]


def bounds(
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    doc: str = "",
) -> dict[str, Any]:
    """Field metadata: numeric bounds applied to the value (or each element of a tuple)."""
    return {"gt": gt, "ge": ge, "lt": lt, "le": le, "doc": doc}


def _describe_range(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']}")
    if meta.get("ge") is not None:
        parts.append(f">= {meta['ge']}")
    if meta.get("lt") is not None:
        parts.append(f"< {meta['lt']}")
    if meta.get("le") is not None:
        parts.append(f"<= {meta['le']}")
    return " and ".join(parts)


def _check_range(value: float, meta: Mapping[str, Any], path: str, source: SourceOf) -> None:
    ok = True
    if meta.get("gt") is not None and not value > meta["gt"]:
        ok = False
    if meta.get("ge") is not None and not value >= meta["ge"]:
        ok = False
    if meta.get("lt") is not None and not value < meta["lt"]:
        ok = False
    if meta.get("le") is not None and not value <= meta["le"]:
        ok = False
    if not ok:
        raise ConfigError(
            source(path), path, f"value {value!r} out of range: must be {_describe_range(meta)}"
        )


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, path: str, meta: Mapping[str, Any], source: SourceOf) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _convert_dataclass(tp, value, path, source)
    if origin is Union or origin is types.UnionType:
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        if len(non_none) == 1:
            return _convert(non_none[0], value, path, meta, source)
        raise TypeError(f"unsupported union in schema at {path}: {tp}")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed or isinstance(value, bool) != any(
            isinstance(a, bool) for a in allowed
        ):
            raise ConfigError(
                source(path),
                path,
                f"{value!r} is not allowed: must be one of {', '.join(repr(a) for a in allowed)}",
            )
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(
                source(path), path, f"expected a list, got {type(value).__name__} {value!r}"
            )
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(value)
            if meta.get("min_len") is not None and len(value) < meta["min_len"]:
                raise ConfigError(
                    source(path),
                    path,
                    f"expected at least {meta['min_len']} elements, got {len(value)}",
                )
        else:
            elem_types = list(args)
            if len(value) != len(args):
                raise ConfigError(
                    source(path),
                    path,
                    f"expected a list of exactly {len(args)} elements, got {len(value)}",
                )
        return tuple(
            _convert(et, v, f"{path}[{i}]", meta, source)
            for i, (et, v) in enumerate(zip(elem_types, value, strict=True))
        )
    if origin is dict:
        key_t, val_t = get_args(tp)
        if key_t is not str:
            raise TypeError(f"only dict[str, X] is supported in schema at {path}")
        if not isinstance(value, Mapping):
            raise ConfigError(
                source(path), path, f"expected a mapping, got {type(value).__name__} {value!r}"
            )
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(source(path), path, f"key {k!r} must be a string")
            out[k] = _convert(val_t, v, f"{path}.{k}" if path else k, meta, source)
        return types.MappingProxyType(out)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(
                source(path), path, f"expected true or false, got {type(value).__name__} {value!r}"
            )
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(
                source(path), path, f"expected an integer, got {type(value).__name__} {value!r}"
            )
        _check_range(value, meta, path, source)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(
                source(path), path, f"expected a number, got {type(value).__name__} {value!r}"
            )
        f = float(value)
        if not math.isfinite(f):
            raise ConfigError(source(path), path, f"expected a finite number, got {value!r}")
        _check_range(f, meta, path, source)
        return f
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(
                source(path), path, f"expected a string, got {type(value).__name__} {value!r}"
            )
        return value
    raise TypeError(f"unsupported type in schema at {path}: {_type_name(tp)}")


def _convert_dataclass(cls: type[T], value: Any, path: str, source: SourceOf) -> T:
    if not isinstance(value, Mapping):
        raise ConfigError(
            source(path),
            path or "(top level)",
            f"expected a mapping with keys {', '.join(f.name for f in dataclasses.fields(cls))},"  # type: ignore[arg-type]
            f" got {type(value).__name__} {value!r}",
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in value:
        if key not in fields:
            kp = f"{path}.{key}" if path else str(key)
            close = [f for f in fields if f.startswith(str(key))] or difflib.get_close_matches(
                str(key), list(fields), n=1, cutoff=0.5
            )
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                source(kp),
                kp,
                f"unknown key{hint}; allowed keys here: {', '.join(sorted(fields))}",
            )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        kp = f"{path}.{name}" if path else name
        if name not in value:
            raise ConfigError(
                source(path), kp, f"missing required value ({_type_name(hints[name])})"
            )
        kwargs[name] = _convert(hints[name], value[name], kp, f.metadata, source)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):

        def make_error(name: str, reason: str) -> ConfigError:
            kp = f"{path}.{name}" if path else name
            return ConfigError(source(kp), kp, reason)

        validate(make_error)
    return obj


def to_plain(obj: Any) -> Any:
    """A config object (dataclasses, mappings, tuples) as plain dicts, lists and scalars."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (dict, types.MappingProxyType)):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [to_plain(v) for v in obj]
    return obj


def convert(cls: type[T], data: Any, source: SourceOf | str) -> T:
    """Convert plain data (from YAML) into an instance of the dataclass ``cls``.

    Args:
        cls: a frozen dataclass describing the schema.
        data: the parsed YAML document.
        source: the file name for messages, or a function from key path to the source.

    Raises:
        ConfigError: naming the source, key path and what is allowed.
    """
    src: SourceOf = (lambda _kp: source) if isinstance(source, str) else source
    return _convert_dataclass(cls, data, "", src)
