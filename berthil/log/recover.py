"""``berthil log recover``: rewrite a truncated session log into a valid MCAP file.

A writer killed mid-session leaves the header, schemas, channels, metadata, attachments
and every closed chunk intact, then at most one partial record. This reads the file
record by record (mcap's stream reader, chunks decompressed and CRC-checked), stops at
the first record that is cut or corrupt, and writes everything before it to a new file
with a summary and indexes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from berthil.errors import BerthilError
from berthil.log.writer import LIBRARY


class LogError(BerthilError):
    """A session log cannot be read or written (the message names the file)."""


@dataclass(frozen=True, slots=True)
class RecoverResult:
    source: Path
    output: Path
    messages: int
    attachments: int
    metadata: int
    complete: bool
    """The source ended with its footer: nothing was missing."""
    stopped_at: str
    """Why reading stopped (``"footer"`` for a complete file)."""
    last_log_time_ns: int | None


def recover(source: Path, output: Path) -> RecoverResult:
    """Copy every readable record of ``source`` into a new valid MCAP ``output``."""
    source, output = Path(source), Path(output)
    if source.resolve() == output.resolve():
        raise LogError(f"{source}: recover needs a different output file")
    try:
        src = open(source, "rb")  # noqa: SIM115  (closed below)
    except OSError as exc:
        raise LogError(f"{source}: cannot open: {exc.strerror or exc}") from exc
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    messages = attachments = metadata = 0
    last: int | None = None
    complete = False
    stopped = "end of file"
    output.parent.mkdir(parents=True, exist_ok=True)
    with src, open(output, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"{LIBRARY} (recovered)")
        try:
            for rec in StreamReader(src, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    if rec.id not in schema_ids:
                        schema_ids[rec.id] = writer.register_schema(
                            rec.name, rec.encoding, rec.data
                        )
                elif isinstance(rec, Channel):
                    if rec.id not in channel_ids:
                        channel_ids[rec.id] = writer.register_channel(
                            rec.topic,
                            rec.message_encoding,
                            schema_ids.get(rec.schema_id, 0),
                            dict(rec.metadata),
                        )
                elif isinstance(rec, Message):
                    if rec.channel_id in channel_ids:
                        writer.add_message(
                            channel_ids[rec.channel_id],
                            rec.log_time,
                            rec.data,
                            rec.publish_time,
                            rec.sequence,
                        )
                        messages += 1
                        last = rec.log_time if last is None else max(last, rec.log_time)
                elif isinstance(rec, Attachment):
                    writer.add_attachment(
                        rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                    )
                    attachments += 1
                elif isinstance(rec, Metadata):
                    writer.add_metadata(rec.name, dict(rec.metadata))
                    metadata += 1
                elif isinstance(rec, Footer):
                    complete = True
                    stopped = "footer"
        except (McapError, CRCValidationError, struct.error, EOFError, ValueError) as exc:
            stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        writer.finish()
    return RecoverResult(
        source=source,
        output=output,
        messages=messages,
        attachments=attachments,
        metadata=metadata,
        complete=complete,
        stopped_at=stopped,
        last_log_time_ns=last,
    )


__all__ = ["LogError", "RecoverResult", "recover"]
