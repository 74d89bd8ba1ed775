"""Typed errors for berthil: one root, each error carries its context.

Every error raised on purpose by berthil derives from :class:`BerthilError`, so
a caller can catch the project's errors without catching programming mistakes.
Each subclass keeps the context that a person needs to act on it (file and
key path for config, node id and frame id for the bus) as attributes, and puts
it in the message too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from berthil.protocol.codec import RejectReason


class BerthilError(Exception):
    """Root of every error berthil raises on purpose."""


class ConfigError(BerthilError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    Attributes:
        source: the file (or ``--set``) the offending value came from.
        key_path: dotted key path with list indices, e.g.
            ``controller.reference.stiffness_n_per_m[1]``.
        reason: what was wrong and what is allowed.
        line, column: 1-based position in ``source`` (YAML syntax errors), or ``None``;
            the message then starts ``source:line:column:``, as compilers print it.
    """

    def __init__(
        self,
        source: str,
        key_path: str,
        reason: str,
        *,
        line: int | None = None,
        column: int | None = None,
    ) -> None:
        self.source = source
        self.key_path = key_path
        self.reason = reason
        self.line = line
        self.column = column
        where = source if line is None else f"{source}:{line}:{column or 1}"
        if key_path:
            where = f"{where}: {key_path}"
        super().__init__(f"{where}: {reason}")


class ModelError(BerthilError):
    """The arm model file cannot be loaded or does not have the expected structure."""


class ProtocolError(BerthilError):
    """A CAN frame cannot be encoded or decoded.

    Attributes:
        frame_id: the CAN identifier concerned, or ``None``.
        node_id: the drive node id concerned, or ``None``.
        reason: why a *received* frame was refused
            (:class:`~berthil.protocol.codec.RejectReason`); ``None`` for encoding errors.
    """

    def __init__(
        self,
        message: str,
        *,
        frame_id: int | None = None,
        node_id: int | None = None,
        reason: RejectReason | None = None,
    ) -> None:
        self.frame_id = frame_id
        self.node_id = node_id
        self.reason = reason
        context = []
        if node_id is not None:
            context.append(f"node {node_id}")
        if frame_id is not None:
            context.append(f"frame 0x{frame_id:03X}")
        prefix = f"[{', '.join(context)}] " if context else ""
        super().__init__(prefix + message)


class BusLoadError(BerthilError):
    """The configured cycle does not fit the CAN bus (the message shows the arithmetic)."""
