"""Reading session logs: messages by topic (finished or truncated files), metadata, summary.

A finished file is read through its summary (seeking); a truncated one, without a
summary, is read front to back in file order (``log_time_order=False``: mcap's
non-seeking reader yields nothing from a truncated file otherwise) and stops at the cut.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from berthil.log.recover import LogError

_READ_ERRORS = (McapError, CRCValidationError, struct.error, EOFError, ValueError)


def _open(path: Path) -> Any:
    try:
        return open(path, "rb")
    except OSError as exc:
        raise LogError(f"{path}: cannot open: {exc.strerror or exc}") from exc


def is_finished(path: Path) -> bool:
    """The file ends with a footer and summary (it was closed properly)."""
    with _open(Path(path)) as f:
        try:
            SeekingReader(f).get_summary()
        except _READ_ERRORS:
            return False
        return True


def channel_topics(path: Path) -> list[str] | None:
    """The topics of a finished file's channels (None for a truncated file)."""
    with _open(Path(path)) as f:
        try:
            summary = SeekingReader(f).get_summary()
        except _READ_ERRORS:
            return None
    return None if summary is None else sorted({c.topic for c in summary.channels.values()})


def iter_messages(
    path: Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[Channel, Message]]:
    """``(channel, message)`` of ``topics`` (all when None) in log-time order if the file is
    finished, else in file order up to the cut."""
    path = Path(path)
    wanted = None if topics is None else set(topics)
    finished = is_finished(path)
    with _open(path) as f:
        try:
            if finished:
                reader: Any = SeekingReader(f)
                it = reader.iter_messages(topics=None if wanted is None else list(wanted))
            else:
                reader = NonSeekingReader(f)
                it = reader.iter_messages(
                    topics=None if wanted is None else list(wanted), log_time_order=False
                )
            for _schema, channel, message in it:
                yield channel, message
        except _READ_ERRORS:
            if finished:
                raise
            return


@dataclass(slots=True)
class LogSummary:
    path: Path
    size_bytes: int
    finished: bool
    library: str = ""
    messages: int = 0
    per_topic: Counter[str] = field(default_factory=Counter)
    schemas: dict[str, str] = field(default_factory=dict)
    """Topic -> schema name."""
    start_ns: int | None = None
    end_ns: int | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[tuple[str, str, int]] = field(default_factory=list)
    """(name, media type, size in bytes)."""
    stopped_at: str = ""

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9


def summarize(path: Path) -> LogSummary:
    """Everything ``berthil log info`` prints, by reading the file front to back."""
    path = Path(path)
    out = LogSummary(
        path=path,
        size_bytes=path.stat().st_size if path.exists() else 0,
        finished=is_finished(path),
    )
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    with _open(path) as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                    out.schemas[rec.topic] = schemas.get(rec.schema_id, "")
                elif isinstance(rec, Message):
                    out.messages += 1
                    out.per_topic[topics.get(rec.channel_id, "?")] += 1
                    t = rec.log_time
                    out.start_ns = t if out.start_ns is None else min(out.start_ns, t)
                    out.end_ns = t if out.end_ns is None else max(out.end_ns, t)
                elif isinstance(rec, Metadata):
                    out.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    out.attachments.append((rec.name, rec.media_type, len(rec.data)))
                elif type(rec).__name__ == "Header":
                    out.library = getattr(rec, "library", "")
            out.stopped_at = "footer"
        except _READ_ERRORS as exc:
            out.stopped_at = f"{type(exc).__name__}: {exc}"
    return out


def format_summary(s: LogSummary) -> str:
    lines = [
        f"file        {s.path} ({s.size_bytes:,} bytes)",
        f"state       {'finished' if s.finished else 'TRUNCATED (berthil log recover FILE)'}"
        + ("" if s.finished else f"; reading stopped at: {s.stopped_at}"),
        f"library     {s.library}",
        f"duration    {s.duration_s:.3f} s, {s.messages:,} messages",
    ]
    for name, data in s.metadata.items():
        lines.append(f"metadata    {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()))
    lines.append("")
    lines.append(f"{'topic':<34}{'schema':<26}{'messages':>10}{'rate [Hz]':>12}")
    for topic, schema in s.schemas.items():
        n = s.per_topic.get(topic, 0)
        rate = n / s.duration_s if s.duration_s > 0 else 0.0
        lines.append(f"{topic:<34}{schema:<26}{n:>10,}{rate:>12.1f}")
    if s.attachments:
        lines.append("")
        for name, media, size in s.attachments:
            lines.append(f"attachment  {name} ({media}, {size:,} bytes)")
    return "\n".join(lines)


__all__ = ["LogSummary", "format_summary", "is_finished", "iter_messages", "summarize"]
