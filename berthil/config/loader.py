"""Load the layered YAML config: defaults, then experiment/hardware files, then ``--set``.

Layers are merged key by key (mappings merge, everything else is replaced
whole), and the loader remembers which layer set each key path, so an error
names the file that holds the offending value.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from berthil.config.typed import convert
from berthil.errors import ConfigError

T = TypeVar("T")

_SET_RE = re.compile(r"^\s*([A-Za-z_][\w.\[\]]*)\s*=(.*)$", re.DOTALL)
_PART_RE = re.compile(r"([A-Za-z_]\w*)((?:\[\d+\])*)")


class _UniqueKeyLoader(yaml.SafeLoader):
    """A SafeLoader that refuses duplicate keys and reads only ``true``/``false`` as booleans.

    PyYAML implements YAML 1.1, where ``yes``, ``no``, ``on`` and ``off`` are booleans
    too, so ``--set bus.accept_overload=yes`` (or ``country: no``) would silently become a
    boolean. Here booleans follow YAML 1.2's core schema: ``true``/``false`` (any of
    ``true``, ``True``, ``TRUE``); every other word stays a string, and a boolean field
    given one is refused by the schema with "expected true or false".
    """

    yaml_implicit_resolvers = {  # noqa: RUF012  (PyYAML reads it from the class)
        first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:bool"]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:bool",
    re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"),
    list("tTfF"),
)


def _load_yaml(text: str, source: str, key_path: str = "") -> Any:
    """Parse ``text`` with the strict loader; a syntax error is one line naming
    ``source:line:column`` (1-based) and the problem."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = " ".join(str(exc.problem or exc.context or "syntax error").split())
        if exc.context and exc.problem:
            problem = f"{problem} ({' '.join(str(exc.context).split())})"
        if mark is None or source == "--set":  # a --set value is one line of its own
            raise ConfigError(source, key_path, f"invalid YAML: {problem}") from None
        raise ConfigError(
            source,
            key_path,
            f"invalid YAML: {problem}",
            line=mark.line + 1,
            column=mark.column + 1,
        ) from None
    except yaml.YAMLError as exc:
        raise ConfigError(source, key_path, f"invalid YAML: {' '.join(str(exc).split())}") from None


def read_yaml(path: Path) -> Any:
    """Read one YAML file; a missing file or a syntax error is a ConfigError naming it."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read file: {exc.strerror or exc}") from exc
    data = _load_yaml(text, str(path))
    return {} if data is None else data


class Layers:
    """The merged document plus, for every key path, the layer that set it."""

    def __init__(self) -> None:
        self.data: dict[str, Any] = {}
        self._sources: dict[str, str] = {}

    def source_of(self, key_path: str) -> str:
        """The layer that set ``key_path`` or its nearest ancestor."""
        kp = key_path
        while kp:
            if kp in self._sources:
                return self._sources[kp]
            kp = re.sub(r"(\.[^.\[\]]+|\[\d+\])$", "", kp)
            if kp == key_path:
                break
        return self._sources.get("", "<config>")

    def merge(self, doc: Any, source: str) -> None:
        if not isinstance(doc, Mapping):
            raise ConfigError(
                source, "(top level)", f"expected a mapping, got {type(doc).__name__}"
            )
        if not self._sources:
            self._sources[""] = source
        self._merge_into(self.data, doc, "", source)

    def _merge_into(
        self, dst: dict[str, Any], src: Mapping[Any, Any], path: str, source: str
    ) -> None:
        for key, value in src.items():
            kp = f"{path}.{key}" if path else str(key)
            if isinstance(value, Mapping) and isinstance(dst.get(key), dict):
                self._sources.setdefault(kp, source)
                self._merge_into(dst[key], value, kp, source)
            else:
                dst[key] = _plain(value)
                self._mark(kp, value, source)

    def _mark(self, kp: str, value: Any, source: str) -> None:
        self._sources[kp] = source
        if isinstance(value, Mapping):
            for k, v in value.items():
                self._mark(f"{kp}.{k}", v, source)
        elif isinstance(value, list):
            for i, v in enumerate(value):
                self._mark(f"{kp}[{i}]", v, source)

    def set_value(self, assignment: str) -> None:
        """Apply one ``key.path[i]=value`` override; the value is parsed as YAML."""
        m = _SET_RE.match(assignment)
        if not m:
            raise ConfigError(
                "--set", assignment, "expected KEY.PATH=VALUE, e.g. bus.control_rate_hz=250"
            )
        key_path, raw = m.group(1), m.group(2).strip()
        value = _load_yaml(raw, "--set", key_path) if raw else None
        steps: list[str | int] = []
        for part in key_path.split("."):
            pm = _PART_RE.fullmatch(part)
            if not pm:
                raise ConfigError("--set", key_path, f"malformed key path component {part!r}")
            steps.append(pm.group(1))
            steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", pm.group(2)))
        node: Any = self.data
        walked = ""
        for step in steps[:-1]:
            walked = _join(walked, step)
            if isinstance(step, int):
                if not isinstance(node, list) or step >= len(node):
                    raise ConfigError("--set", walked, "no such list element to override")
                node = node[step]
            else:
                if not isinstance(node, dict):
                    raise ConfigError("--set", walked, "parent is not a mapping")
                node = node.setdefault(step, {})
        last = steps[-1]
        if isinstance(last, int):
            if not isinstance(node, list) or last >= len(node):
                raise ConfigError("--set", key_path, "no such list element to override")
            node[last] = value
        else:
            if not isinstance(node, dict):
                raise ConfigError("--set", key_path, "parent is not a mapping")
            node[last] = value
        self._mark(key_path, value, "--set")


def _join(path: str, step: str | int) -> str:
    if isinstance(step, int):
        return f"{path}[{step}]"
    return f"{path}.{step}" if path else step


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def load_layers(
    cls: type[T],
    files: Iterable[Path],
    overrides: Sequence[str] = (),
) -> T:
    """Merge the YAML ``files`` in order, apply ``overrides`` and convert to ``cls``."""
    layers = Layers()
    for path in files:
        layers.merge(read_yaml(Path(path)), str(path))
    for assignment in overrides:
        layers.set_value(assignment)
    return convert(cls, layers.data, layers.source_of)


def load_file(cls: type[T], path: Path) -> T:
    """Load one complete YAML file into ``cls`` (no layering)."""
    return convert(cls, read_yaml(Path(path)), str(path))
