"""Read, inspect and repair rosbag2-layout MCAP bags.

Reading uses the ``mcap`` library (``mcap.reader.make_reader``) and needs no ROS; only
:func:`deserialize`/:func:`read_messages` import rclpy and the message packages.

A writer killed with SIGKILL leaves an MCAP file without summary and footer, and possibly with a partly
written last chunk. :func:`recover` scans such a file record by record (each MCAP record is framed by an
opcode and a length), keeps every record that is complete and every chunk whose CRC checks, and writes a new,
complete bag; :func:`read_bag` can do the same scan on the fly with ``allow_truncated=True``.
"""

from __future__ import annotations

import heapq
import importlib
import io
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from .errors import BagError, TypeNotFoundError, repair_command
from .qos import parse_qos_profiles
from .schema import normalize_type_name
from .writer import BagWriter, TopicRecord

__all__ = [
    "BagInfo",
    "BagMessage",
    "RecoveryReport",
    "bag_info",
    "deserialize",
    "message_class",
    "read_bag",
    "read_messages",
    "recover",
    "storage_files",
]

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_RECORD_SIZE = 1 + 8 + 8 + 8 + 4
_RECORD_HEADER = struct.Struct("<BQ")


class BagMessage(NamedTuple):
    """One recorded message: ``for topic, type_name, log_time_ns, data in read_bag(path)``."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class BagInfo:
    """Summary of a bag.

    Attributes
    ----------
    path : Path
        The bag directory (or the .mcap file when given one directly).
    files : tuple of Path
        Storage files.
    size_bytes : int
        Total size of the storage files.
    message_count : int
        Messages in the bag (for an incomplete file: in its complete chunks).
    start_ns, end_ns : int
        Log time of the first and last message (0 when empty).
    topics : tuple of TopicRecord
        Topics with type, QoS, type hash and message count, in channel order.
    compression : tuple of str
        Chunk compressions used ("" for uncompressed).
    complete : bool
        False if a storage file lacks its summary/footer (writer killed): run :func:`recover`.
    """

    path: Path
    files: tuple[Path, ...]
    size_bytes: int
    message_count: int
    start_ns: int
    end_ns: int
    topics: tuple[TopicRecord, ...]
    compression: tuple[str, ...]
    complete: bool

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``."""
        return self.end_ns - self.start_ns

    def topic(self, name: str) -> TopicRecord:
        """The topic called ``name`` (KeyError if absent)."""
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(name)


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` salvaged.

    Attributes
    ----------
    source, output : Path
        The damaged bag and the repaired bag directory.
    message_count : int
        Messages written to the repaired bag.
    chunks_recovered : int
        Complete chunks whose CRC checked.
    chunks_corrupt : int
        Complete chunk records that failed to decompress or whose CRC did not match (skipped).
    messages_without_channel : int
        Messages skipped because their channel/schema record was lost.
    bytes_discarded : int
        Bytes after the last complete record (the torn tail); 0 for a complete file.
    source_complete : bool
        Whether the source already had its summary and footer.
    """

    source: Path
    output: Path
    message_count: int
    chunks_recovered: int
    chunks_corrupt: int
    messages_without_channel: int
    bytes_discarded: int
    source_complete: bool


# ---------------------------------------------------------------------- files
def _bag_dir(path: Path) -> Path:
    return path if path.is_dir() else path.parent


def _load_metadata(bag_dir: Path) -> dict[str, Any] | None:
    meta = bag_dir / "metadata.yaml"
    if not meta.is_file():
        return None
    try:
        data = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"cannot read {meta}: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("rosbag2_bagfile_information"), dict):
        raise BagError(f"{meta} has no rosbag2_bagfile_information mapping")
    return data["rosbag2_bagfile_information"]


def storage_files(path: str | os.PathLike[str]) -> list[Path]:
    """The .mcap files of a bag: ``relative_file_paths`` of metadata.yaml, else every ``*.mcap``.

    Raises
    ------
    BagError
        If the path does not exist or holds no .mcap file.
    """
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise BagError(f"bag {p} does not exist")
    files: list[Path] = []
    try:
        meta = _load_metadata(p)
    except BagError:
        meta = None
    if meta:
        files = [p / Path(str(rel)).name for rel in meta.get("relative_file_paths") or []]
        files = [f for f in files if f.is_file()]
    if not files:
        files = sorted(p.glob("*.mcap"))
    if not files:
        raise BagError(f"bag {p} contains no .mcap file")
    return files


def _is_complete(file: Path) -> bool:
    """True if the file ends with a footer record and the MCAP magic."""
    try:
        with open(file, "rb") as fp:
            size = fp.seek(0, io.SEEK_END)
            if size < 2 * len(_MAGIC) + _FOOTER_RECORD_SIZE:
                return False
            fp.seek(-(len(_MAGIC) + _FOOTER_RECORD_SIZE), io.SEEK_END)
            tail = fp.read(len(_MAGIC) + _FOOTER_RECORD_SIZE)
    except OSError as exc:
        raise BagError(f"cannot read bag file {file}: {exc.strerror or exc}") from exc
    return tail[0] == Opcode.FOOTER and tail[-len(_MAGIC) :] == _MAGIC


# ---------------------------------------------------------------------- scanning (damaged files)
@dataclass
class _ScanResult:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks_ok: int = 0
    chunks_corrupt: int = 0
    orphans: int = 0
    end_offset: int = 0
    file_size: int = 0
    reached_data_end: bool = False


def _scan(file: Path, result: _ScanResult) -> Iterator[tuple[Channel, Schema, Message]]:
    """Yield the messages of every complete record/chunk of ``file`` in file order.

    ``result`` collects schemas, channels and counters; ``result.end_offset`` is the end of the last
    complete record (or of the data section).
    """
    try:
        fp = open(file, "rb")  # closed in the finally below
    except OSError as exc:
        raise BagError(f"cannot read bag file {file}: {exc.strerror or exc}") from exc
    try:
        result.file_size = fp.seek(0, io.SEEK_END)
        fp.seek(0)
        if fp.read(len(_MAGIC)) != _MAGIC:
            raise BagError(f"{file} is not an MCAP file (bad magic)")
        offset = len(_MAGIC)
        result.end_offset = offset
        while True:
            head = fp.read(_RECORD_HEADER.size)
            if len(head) < _RECORD_HEADER.size:
                break
            opcode, length = _RECORD_HEADER.unpack(head)
            if opcode == 0 or length > result.file_size - offset - _RECORD_HEADER.size:
                break  # torn or zero-filled tail
            body = fp.read(length)
            if len(body) < length:
                break
            offset += _RECORD_HEADER.size + length
            result.end_offset = offset
            if opcode == Opcode.DATA_END:
                result.reached_data_end = True
                break
            yield from _records_to_messages(opcode, body, result)
    finally:
        fp.close()


def _records_to_messages(
    opcode: int, body: bytes, result: _ScanResult
) -> Iterator[tuple[Channel, Schema, Message]]:
    stream = ReadDataStream(io.BytesIO(body))
    records: list[Any]
    try:
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            records = breakup_chunk(chunk, validate_crc=True)
            result.chunks_ok += 1
        elif opcode == Opcode.SCHEMA:
            records = [Schema.read(stream)]
        elif opcode == Opcode.CHANNEL:
            records = [Channel.read(stream)]
        elif opcode == Opcode.MESSAGE:
            records = [Message.read(stream, len(body))]
        else:
            return
    except Exception:  # any decoding failure: a corrupt record, skip it
        if opcode == Opcode.CHUNK:
            result.chunks_corrupt += 1
        return
    for record in records:
        if isinstance(record, Schema):
            result.schemas[record.id] = record
        elif isinstance(record, Channel):
            result.channels[record.id] = record
        elif isinstance(record, Message):
            channel = result.channels.get(record.channel_id)
            schema = result.schemas.get(channel.schema_id) if channel is not None else None
            if channel is None or schema is None:
                result.orphans += 1
                continue
            yield channel, schema, record


# ---------------------------------------------------------------------- reading
def _iter_file(file: Path, topics: list[str] | None, allow_truncated: bool) -> Iterator[BagMessage]:
    if _is_complete(file):
        try:
            with open(file, "rb") as fp:
                reader = make_reader(fp)
                for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                    type_name = schema.name if schema is not None else ""
                    yield BagMessage(channel.topic, type_name, message.log_time, message.data)
        except BagError:
            raise
        except Exception as exc:  # mcap raises several unrelated exception types on corrupt input
            raise BagError(f"cannot read bag file {file}: {exc}") from exc
        return
    if not allow_truncated:
        raise BagError(
            f"bag file {file} is incomplete (no summary/footer: its writer was killed, or the file was cut); "
            f"repair it with `{repair_command(file.parent)}` (writes {file.parent}_recovered)"
        )
    wanted = set(topics) if topics is not None else None
    found = [
        BagMessage(ch.topic, sc.name, msg.log_time, msg.data)
        for ch, sc, msg in _scan(file, _ScanResult())
        if wanted is None or ch.topic in wanted
    ]
    found.sort(key=lambda m: m.log_time_ns)  # stable: file order among equal times
    yield from found


def read_bag(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    allow_truncated: bool = False,
) -> Iterator[BagMessage]:
    """Iterate a bag's messages in log-time order.

    Parameters
    ----------
    path : str or Path
        Bag directory or .mcap file.
    topics : iterable of str, optional
        Only these topics.
    allow_truncated : bool
        Read the complete chunks of an unfinished file (killed writer) instead of raising.

    Yields
    ------
    BagMessage
        ``(topic, type_name, log_time_ns, data)`` with ``data`` the CDR bytes.

    Raises
    ------
    BagError
        If the bag is missing, unreadable, or incomplete and ``allow_truncated`` is False.
    """
    topic_list = list(topics) if topics is not None else None
    files = storage_files(path)
    if len(files) == 1:
        yield from _iter_file(files[0], topic_list, allow_truncated)
        return
    yield from heapq.merge(
        *(_iter_file(f, topic_list, allow_truncated) for f in files), key=lambda m: m.log_time_ns
    )


@lru_cache(maxsize=256)
def message_class(type_name: str) -> type:
    """The generated Python class of ``pkg/msg/Type`` (imported from ``pkg.msg``).

    Raises
    ------
    TypeNotFoundError
        If the package is not importable (e.g. the workspace's install/ is not on PYTHONPATH).
    """
    pkg, kind, name = normalize_type_name(type_name).split("/")
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise TypeNotFoundError(
            f"cannot import message class {type_name}: {exc} (is the package built and its install "
            "prefix sourced / on PYTHONPATH?)"
        ) from None


def deserialize(type_name: str, data: bytes) -> Any:
    """Deserialize CDR ``data`` into an rclpy message of ``type_name``."""
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, message_class(type_name))


def read_messages(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    allow_truncated: bool = False,
) -> Iterator[tuple[str, Any, int]]:
    """Iterate ``(topic, rclpy message, log_time_ns)`` in log-time order (see :func:`read_bag`)."""
    for m in read_bag(path, topics, allow_truncated=allow_truncated):
        yield m.topic, deserialize(m.type_name, m.data), m.log_time_ns


# ---------------------------------------------------------------------- info
def _topic_record(channel: Channel, schema: Schema | None, count: int) -> TopicRecord:
    try:
        qos = tuple(parse_qos_profiles(channel.metadata.get("offered_qos_profiles", "")))
    except ValueError:
        qos = ()
    return TopicRecord(
        name=channel.topic,
        type_name=schema.name if schema is not None else "",
        qos=qos,
        type_hash=channel.metadata.get("topic_type_hash", ""),
        message_count=count,
    )


def bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Summarize a bag from its MCAP summary (or, for an unfinished file, by scanning it).

    Raises
    ------
    BagError
        If the bag is missing or unreadable.
    """
    p = Path(path)
    files = storage_files(p)
    topics: dict[str, TopicRecord] = {}
    compressions: set[str] = set()
    count = 0
    start: int | None = None
    end: int | None = None
    complete = True
    size = 0
    for file in files:
        size += file.stat().st_size
        if _is_complete(file):
            try:
                with open(file, "rb") as fp:
                    summary = make_reader(fp).get_summary()
            except Exception as exc:
                raise BagError(f"cannot read bag file {file}: {exc}") from exc
            if summary is None or summary.statistics is None:
                raise BagError(f"bag file {file} has no summary statistics")
            stats = summary.statistics
            per_channel = {cid: summary.channels[cid] for cid in summary.channels}
            file_count = stats.message_count
            counts = {cid: stats.channel_message_counts.get(cid, 0) for cid in per_channel}
            schemas = summary.schemas
            compressions.update(ci.compression for ci in summary.chunk_indexes)
            times = (stats.message_start_time, stats.message_end_time) if file_count else None
        else:
            complete = False
            scan = _ScanResult()
            counts = {}
            times_list: list[int] = []
            for ch, _sc, msg in _scan(file, scan):
                counts[ch.id] = counts.get(ch.id, 0) + 1
                times_list.append(msg.log_time)
            per_channel = dict(scan.channels)
            schemas = scan.schemas
            file_count = len(times_list)
            times = (min(times_list), max(times_list)) if times_list else None
        count += file_count
        if times is not None:
            start = times[0] if start is None else min(start, times[0])
            end = times[1] if end is None else max(end, times[1])
        for cid, channel in per_channel.items():
            rec = _topic_record(channel, schemas.get(channel.schema_id), counts.get(cid, 0))
            old = topics.get(rec.name)
            if old is not None:
                rec = TopicRecord(rec.name, rec.type_name, rec.qos, rec.type_hash,
                                  old.message_count + rec.message_count)
            topics[rec.name] = rec
    return BagInfo(
        path=p,
        files=tuple(files),
        size_bytes=size,
        message_count=count,
        start_ns=start or 0,
        end_ns=end or 0,
        topics=tuple(topics.values()),
        compression=tuple(sorted(compressions)),
        complete=complete,
    )


# ---------------------------------------------------------------------- repair
def recover(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str] | None = None,
    *,
    compression: str = "zstd",
) -> RecoveryReport:
    """Write a complete bag from what a (possibly killed) writer left.

    Every complete record of each storage file is kept: chunks whose CRC checks (with the schema and
    channel records inside them) and any records outside chunks. A torn last record -- the chunk being
    written when the process died -- is discarded, as is everything that was still buffered in the
    writer's open chunk. The source is not modified.

    Parameters
    ----------
    path : str or Path
        Damaged bag directory or .mcap file.
    output : str or Path, optional
        New bag directory (must not exist or be empty); default ``<bag dir>_recovered`` beside the source.
    compression : {"zstd", "lz4", "none"}
        Chunk compression of the repaired bag.

    Returns
    -------
    RecoveryReport

    Raises
    ------
    BagError
        If the source is not an MCAP file or the output cannot be written.
    """
    source = Path(path)
    files = storage_files(source)
    bag_dir = _bag_dir(source)
    out = Path(output) if output is not None else bag_dir.with_name(bag_dir.name + "_recovered")
    complete = all(_is_complete(f) for f in files)
    writer = BagWriter(out, compression=compression, flush_interval_s=None, flush_latched=False)
    chunks_ok = chunks_bad = orphans = discarded = written = 0
    try:
        try:
            meta = _load_metadata(bag_dir)
        except BagError:
            meta = None
        for key, value in ((meta or {}).get("custom_data") or {}).items():
            writer.set_custom_data(str(key), str(value))
        writer.set_custom_data("recovered_from", str(source))
        for file in files:
            scan = _ScanResult()
            known: set[str] = set(writer.topics)
            for channel, schema, message in _scan(file, scan):
                if channel.topic not in known:
                    writer.add_recorded_topic(
                        channel.topic,
                        schema.name,
                        schema.encoding,
                        schema.data.decode("utf-8", errors="replace"),
                        dict(channel.metadata),
                    )
                    known.add(channel.topic)
                writer.write(channel.topic, message.data, message.log_time, message.publish_time,
                             message.sequence)
                written += 1
            # channels that were declared but never got a message are kept too
            for channel in scan.channels.values():
                declared = scan.schemas.get(channel.schema_id)
                if channel.topic not in known and declared is not None:
                    writer.add_recorded_topic(
                        channel.topic, declared.name, declared.encoding,
                        declared.data.decode("utf-8", errors="replace"), dict(channel.metadata),
                    )
                    known.add(channel.topic)
            chunks_ok += scan.chunks_ok
            chunks_bad += scan.chunks_corrupt
            orphans += scan.orphans
            if not scan.reached_data_end:
                discarded += scan.file_size - scan.end_offset
    finally:
        writer.close()
    return RecoveryReport(
        source=source,
        output=out,
        message_count=written,
        chunks_recovered=chunks_ok,
        chunks_corrupt=chunks_bad,
        messages_without_channel=orphans,
        bytes_discarded=discarded,
        source_complete=complete,
    )
