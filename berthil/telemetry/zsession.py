"""Opening Zenoh sessions: the controller's (listens) and a tool's (connects).

Defaults (``telemetry.zenoh``): peer mode listening on ``tcp/127.0.0.1:7447`` with
multicast scouting off, so ``berthil monitor`` / ``record`` on the same host connect to
it with no configuration and nothing is ever sent to a multicast group. A JSON5 file
(``telemetry.zenoh.config_path``, examples in ``config/zenoh/``) replaces mode and
endpoints for multi-host setups (router, client, TLS, access control).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import zenoh

from berthil.errors import BerthilError
from berthil.paths import resolve

if TYPE_CHECKING:
    from berthil.config.telemetry_schema import ZenohConfig


class TelemetryError(BerthilError):
    """Telemetry could not start or its helper process failed (the message says why)."""


def _base(path: str | None) -> Any:
    if path is None:
        return zenoh.Config()
    p = resolve(path)
    try:
        return zenoh.Config.from_file(str(p))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise TelemetryError(f"zenoh config {p}: {exc}") from exc


def _insert(cfg: zenoh.Config, key: str, value: object) -> None:
    cfg.insert_json5(key, json.dumps(value))


def controller_config(zcfg: ZenohConfig) -> Any:
    """The config of the session that publishes (mode and endpoints from ``zcfg``)."""
    if zcfg.config_path is not None:
        return _base(zcfg.config_path)
    cfg = zenoh.Config()
    _insert(cfg, "mode", zcfg.mode)
    _insert(cfg, "listen/endpoints", list(zcfg.listen))
    _insert(cfg, "connect/endpoints", list(zcfg.connect))
    _insert(cfg, "scouting/multicast/enabled", False)
    return cfg


def tool_config(
    zcfg: ZenohConfig, *, connect: Sequence[str] = (), config_path: str | None = None
) -> Any:
    """The config of a tool (monitor, record): a peer that connects, listens nowhere.

    ``connect`` defaults to the controller's listen endpoints; ``config_path`` (a JSON5
    file) replaces everything.
    """
    if config_path is not None:
        return _base(config_path)
    endpoints = list(connect) or list(zcfg.connect if zcfg.mode == "client" else zcfg.listen)
    cfg = zenoh.Config()
    _insert(cfg, "mode", "peer")
    _insert(cfg, "listen/endpoints", [])
    _insert(cfg, "connect/endpoints", endpoints)
    _insert(cfg, "scouting/multicast/enabled", False)
    return cfg


def open_session(cfg: zenoh.Config, what: str) -> zenoh.Session:
    """``zenoh.open`` with an error that says which session and why."""
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:  # e.g. the port is taken
        raise TelemetryError(f"cannot open the zenoh session of {what}: {exc}") from exc


__all__ = ["TelemetryError", "controller_config", "open_session", "tool_config"]
