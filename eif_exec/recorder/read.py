"""Reading a job recording back: a finished file, or the part of one written so far.

* :func:`read_recording` reads a finished (closed) recording through the summary with
  ``mcap``'s seeking reader, chunk CRCs checked (and, on request, the data section CRC); it
  raises when the file is not a whole MCAP file.
* :func:`read_partial` reads whatever a file holds: a finished one, one still being
  written, or one cut short by a SIGKILL or a copy. It streams records from the start up to
  the last *whole* record (:func:`complete_prefix`), so a half-written chunk at the end is
  simply not there, and it stops without raising at the first record that does not decode
  or fails its CRC: the result is the messages of every whole chunk before that point,
  in file order, with ``complete=False`` and ``stopped`` saying why.
* :func:`read_any` tries the first and falls back to the second.

Messages come in file order (the order they were recorded in), not sorted by log time, so
a truncated read is always a prefix of the full one.
"""

from __future__ import annotations

import io
import json
import os
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import IO, Any

from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from eif_exec.events import EVENT_ADAPTER, Event

MAGIC_SIZE = 8
_RECORD_HEADER = struct.Struct("<BQ")

Source = str | os.PathLike[str] | bytes | IO[bytes]
"""A path, the bytes of a recording, or a binary file opened for reading (seekable)."""


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One message: its channel's topic and schema name, times in ns since the epoch."""

    topic: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes = field(repr=False)

    def json(self) -> Any:
        """The message decoded from JSON (every channel of a recording is JSON)."""
        return json.loads(self.data)


@dataclass(slots=True)
class Recording:
    """What was read from a recording.

    ``schemas``: name -> (encoding, schema data); ``channels``: topic -> (message encoding,
    schema name); ``metadata``: record name -> key/values (the recorder writes ``job``);
    ``attachments``: name -> data. ``complete`` is True when the footer was read;
    ``stopped`` is why a partial read ended early (None for a whole file).
    """

    messages: list[RecordedMessage] = field(default_factory=list)
    schemas: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    channels: dict[str, tuple[str, str]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = False
    stopped: str | None = None

    def topic(self, topic: str) -> list[RecordedMessage]:
        """The messages of one topic, in file order."""
        return [m for m in self.messages if m.topic == topic]

    def events(self) -> list[Event]:
        """The job's events (``/eif/events``), validated back into ``Event`` models (the
        defects' ``frame_jpeg`` is not among them: see ``/eif/defect/frame``)."""
        return [EVENT_ADAPTER.validate_json(m.data) for m in self.topic("/eif/events")]


@contextmanager
def _opened(source: Source) -> Iterator[IO[bytes]]:
    if isinstance(source, bytes):
        yield io.BytesIO(source)
    elif isinstance(source, str | os.PathLike):
        with open(source, "rb") as f:
            yield f
    else:
        yield source


def _schema_name(schema: Schema | None) -> str:
    return "" if schema is None else schema.name


def read_recording(source: Source, *, verify_data_crc: bool = False) -> Recording:
    """A finished recording, read through its summary with chunk CRCs validated.

    ``verify_data_crc`` also streams the whole file once to check the data section CRC.
    Raises ``mcap.exceptions.McapError`` or ``ValueError`` (a CRC mismatch, a truncated or
    unfinished file: use :func:`read_partial` for those); ``OSError`` when unreadable.
    """
    with _opened(source) as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("recording has no summary: not finished (read_partial reads it)")
        rec = Recording(complete=True)
        for schema in summary.schemas.values():
            rec.schemas[schema.name] = (schema.encoding, schema.data)
        for channel in summary.channels.values():
            name = _schema_name(summary.schemas.get(channel.schema_id))
            rec.channels[channel.topic] = (channel.message_encoding, name)
        for schema_, channel, message in reader.iter_messages(log_time_order=False):
            rec.messages.append(
                RecordedMessage(
                    topic=channel.topic,
                    schema=_schema_name(schema_),
                    log_time_ns=message.log_time,
                    publish_time_ns=message.publish_time,
                    sequence=message.sequence,
                    data=message.data,
                )
            )
        for metadata in reader.iter_metadata():
            rec.metadata[metadata.name] = dict(metadata.metadata)
        for attachment in reader.iter_attachments():
            rec.attachments[attachment.name] = attachment.data
        if verify_data_crc:
            f.seek(0)
            for _ in StreamReader(f, validate_crcs=True).records:
                pass
        return rec


def complete_prefix(source: Source) -> int:
    """The length in bytes of the leading run of whole records (with the magic): what of a
    file still being written, or cut short, can be read. 0 when not even the magic is
    there. Serving only this prefix gives a client a file without a torn record at the end.
    """
    with _opened(source) as f:
        return _complete_prefix(f)


def _complete_prefix(f: IO[bytes]) -> int:
    size: int = f.seek(0, io.SEEK_END)
    if size < MAGIC_SIZE:
        return 0
    pos = MAGIC_SIZE
    while pos + _RECORD_HEADER.size <= size:
        f.seek(pos)
        opcode, length = _RECORD_HEADER.unpack(f.read(_RECORD_HEADER.size))
        end: int = pos + _RECORD_HEADER.size + length
        if end > size:
            break
        pos = end
        if opcode == Opcode.FOOTER:
            return pos + MAGIC_SIZE if pos + MAGIC_SIZE <= size else pos
    return pos


class _Prefix(io.RawIOBase):
    """The first ``limit`` bytes of ``f``, as a readable stream."""

    def __init__(self, f: IO[bytes], limit: int) -> None:
        self._f = f
        self._left = limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        n = min(len(view), self._left)
        if n <= 0:
            return 0
        data = self._f.read(n)
        view[: len(data)] = data
        self._left -= len(data)
        return len(data)


def stream_messages(path: str | os.PathLike[str], topics: set[str]) -> Iterator[RecordedMessage]:
    """The messages of ``topics`` in file order, streamed (one chunk in memory at a time)
    from the whole records of the file at ``path``, finished or not; a record that does not
    decode or fails its CRC ends the stream, as :func:`read_partial`'s read."""
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    with open(path, "rb") as f:
        end = _complete_prefix(f)
        f.seek(0)
        records = StreamReader(_Prefix(f, end), validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception:  # EndOfFile at the cut, or a damaged record: the rest is lost
                return
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is not None and channel.topic in topics:
                    yield RecordedMessage(
                        topic=channel.topic,
                        schema=_schema_name(schemas.get(channel.schema_id)),
                        log_time_ns=record.log_time,
                        publish_time_ns=record.publish_time,
                        sequence=record.sequence,
                        data=record.data,
                    )


def read_partial(source: Source) -> Recording:
    """Everything readable in ``source``, which may be truncated anywhere, never raising for
    a truncated or corrupt file (``OSError`` when it cannot be opened at all).

    Reads the whole records before the cut with chunk and data CRCs validated; a record that
    does not decode or fails its CRC ends the read (``stopped`` says which), so the result
    is a prefix of the messages a whole read gives. ``complete`` is True only when the
    footer and the closing magic were read.
    """
    rec = Recording()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    footer = False
    with _opened(source) as f:
        size = f.seek(0, io.SEEK_END)
        end = _complete_prefix(f)
        f.seek(0)
        try:
            for record in StreamReader(_Prefix(f, end), validate_crcs=True).records:
                if isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise ValueError(f"message on unknown channel {record.channel_id}")
                    rec.messages.append(
                        RecordedMessage(
                            topic=channel.topic,
                            schema=_schema_name(schemas.get(channel.schema_id)),
                            log_time_ns=record.log_time,
                            publish_time_ns=record.publish_time,
                            sequence=record.sequence,
                            data=record.data,
                        )
                    )
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                    rec.schemas[record.name] = (record.encoding, record.data)
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    name = _schema_name(schemas.get(record.schema_id))
                    rec.channels[record.topic] = (record.message_encoding, name)
                elif isinstance(record, Metadata):
                    rec.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    rec.attachments[record.name] = record.data
                elif isinstance(record, Footer):
                    footer = rec.complete = True
        except EndOfFile:
            # the end of the whole records; after the footer, a torn closing magic
            rec.complete = False
        except Exception as exc:  # a salvage reader: any failure ends the read, keeps the rest
            rec.complete = False
            rec.stopped = f"{type(exc).__name__}: {exc} (whole records: {end} of {size} bytes)"
    if not rec.complete and rec.stopped is None:
        what = "the closing magic" if footer else "footer"
        rec.stopped = f"truncated: no {what} (whole records: {end} of {size} bytes)"
    return rec


def read_any(source: Source) -> Recording:
    """:func:`read_recording` when ``source`` is a whole recording, else
    :func:`read_partial`."""
    try:
        return read_recording(source)
    except Exception:
        if not isinstance(source, bytes | str | os.PathLike):
            source.seek(0)
        return read_partial(source)
