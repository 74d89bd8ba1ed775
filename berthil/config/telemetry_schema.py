"""Config schema of telemetry over Zenoh and the MCAP session logs (``telemetry:``, ``log:``).

There are no defaults here: every value lives, with a comment, in config/default.yaml.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from berthil.config.typed import bounds
from berthil.errors import ConfigError

MakeErrorFn = Callable[[str, str], ConfigError]

_ROBOT_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/\S+$")


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """How the telemetry process joins Zenoh (default: a peer listening on loopback)."""

    enabled: bool
    mode: Literal["peer", "client", "router"]
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    config_path: str | None  # a zenoh JSON5 file; replaces mode, listen and connect
    wait_for_subscriber_s: float = field(metadata=bounds(ge=0.0, le=60.0))

    def validate(self, make_error: MakeErrorFn) -> None:
        for name, endpoints in (("listen", self.listen), ("connect", self.connect)):
            for i, endpoint in enumerate(endpoints):
                if not _ENDPOINT_RE.match(endpoint):
                    raise make_error(
                        f"{name}[{i}]",
                        f"{endpoint!r} is not a zenoh endpoint like 'tcp/127.0.0.1:7447'",
                    )


@dataclass(frozen=True, slots=True)
class ParamsChannelConfig:
    """The optional parameter channel ``berthil/<robot>/params/<key.path>`` (off by default)."""

    enabled: bool
    allowed: tuple[str, ...]  # config key paths a put may ask to change


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    """Live telemetry: the key space ``berthil/<robot>/...`` published by a helper process."""

    enabled: bool
    robot: str
    zenoh: ZenohConfig
    drives_every_n_cycles: int = field(metadata=bounds(ge=1, le=100_000))
    truth_every_n_cycles: int = field(metadata=bounds(ge=1, le=100_000))
    queue_bytes: int = field(metadata=bounds(ge=65_536, le=1 << 30))
    when_full: Literal["auto", "drop", "wait"]
    start_timeout_s: float = field(metadata=bounds(gt=0.0, le=120.0))
    process_nice: int = field(metadata=bounds(ge=0, le=19))
    params: ParamsChannelConfig

    def validate(self, make_error: MakeErrorFn) -> None:
        if not _ROBOT_RE.match(self.robot):
            raise make_error(
                "robot",
                f"{self.robot!r} must be one key-expression chunk: letters, digits, '_', '.', '-'",
            )


@dataclass(frozen=True, slots=True)
class LogConfig:
    """MCAP session logs: one file per session under ``folder``."""

    enabled: bool
    folder: str
    chunk_size_bytes: int = field(metadata=bounds(ge=4096, le=64 * 1024 * 1024))
    flush_interval_s: float = field(metadata=bounds(gt=0.0, le=10.0))
    compression: Literal["zstd", "lz4", "none"]
    joint_states_every_n_cycles: int = field(metadata=bounds(ge=1, le=100_000))
