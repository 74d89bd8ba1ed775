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
    """A SafeLoader that refuses duplicate keys instead of keeping the last one."""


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


def read_yaml(path: Path) -> Any:
    """Read one YAML file; a missing file or a syntax error is a ConfigError naming it."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read file: {exc.strerror or exc}") from exc
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), "", f"invalid YAML: {exc}") from exc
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
        try:
            value = yaml.safe_load(raw) if raw else None
        except yaml.YAMLError as exc:
            raise ConfigError("--set", key_path, f"value is not valid YAML: {exc}") from exc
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
