"""Write MCAP bags in the rosbag2 (Jazzy) layout, from already-serialized CDR messages.

A bag is a directory ``<dir>/`` with ``<dir name>_0.mcap`` and ``metadata.yaml`` (version 9) that ``ros2 bag``,
Foxglove and ``rosbags`` open: profile ``ros2``, schema encoding ``ros2msg``, message encoding ``cdr``, channel
QoS and type-hash metadata, and the ``rosbag2`` metadata record at close. Crash safe: the file is unbuffered and
chunks are completed by size, by time, after each latched message and on :meth:`BagWriter.flush`, so a SIGKILL
loses at most the open chunk; :func:`incision_planner.bag.reader.recover` rebuilds the rest. Nothing here imports
ROS but :meth:`BagWriter.write_message` (rclpy serialization). Details: ``doc/design.md`` (Bags).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType
from typing import Any

import mcap
from mcap.writer import CompressionType, Writer

from .errors import BagError, BagLimitError
from .qos import QosSpec, dump_qos_profiles, parse_qos_profiles, qos_profile_dicts, yaml_dump
from .schema import message_schema, normalize_type_name

__all__ = ["ROS_DISTRO", "UNBOUNDED", "BagLimits", "BagWriter", "TopicRecord", "bag_file_name", "free_bytes",
           "message_type_name"]

ROS_DISTRO = "jazzy"
METADATA_VERSION = 9
_LIBRARY = f"incision_planner.bag; mcap-python {mcap.__version__}"
#: MCAP bytes a message adds besides its data: the message record's header (31) and its chunk index entry (16).
_MESSAGE_OVERHEAD = 47
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def bag_file_name(bag_dir: Path, index: int = 0) -> str:
    """rosbag2's name for the ``index``-th storage file of the bag directory ``bag_dir``."""
    return f"{bag_dir.name}_{index}.mcap"


def message_type_name(msg_or_class: Any) -> str:
    """``pkg/msg/Type`` of a generated rclpy message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    module = cls.__module__.split(".")
    if len(module) < 2 or module[1] not in {"msg", "srv", "action"}:
        raise TypeError(f"{cls!r} is not a generated ROS 2 interface class")
    return f"{module[0]}/{module[1]}/{cls.__name__}"


@dataclass(frozen=True)
class BagLimits:
    """Disk bounds of one bag, in bytes (0 = unbounded).

    max_bytes : the bag's storage file may not grow beyond this. Counted before each message as the bytes
        already in the file plus the open chunk's uncompressed records, so the file stays below it but for the
        chunk headers and the summary written at close (indexes and statistics, a few kB).
    min_free_bytes : the free space the bag's file system must keep: checked when the bag is created and each
        time a chunk reaches the disk.
    """

    max_bytes: int = 0
    min_free_bytes: int = 0

    def __post_init__(self) -> None:
        for name in ("max_bytes", "min_free_bytes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")

    def check_free(self, path: Path) -> None:
        """Raise :class:`BagLimitError` when the file system of ``path`` (or of its nearest existing parent)
        has less than ``min_free_bytes`` free."""
        if self.min_free_bytes and (free := free_bytes(path)) < self.min_free_bytes:
            raise BagLimitError(f"bag {path}: {free} bytes free on its file system, below the floor of "
                                f"{self.min_free_bytes} bytes (min_free_bytes)")


#: No disk bounds (the default of a writer).
UNBOUNDED = BagLimits()


def free_bytes(path: Path) -> int:
    """Bytes an unprivileged process may still write on the file system holding ``path`` (or, when ``path``
    does not exist yet, its nearest existing parent)."""
    existing = Path(path).absolute()
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    stats = os.statvfs(existing)
    return stats.f_bavail * stats.f_frsize


@dataclass(frozen=True)
class TopicRecord:
    """A topic of a bag as recorded.

    Attributes
    ----------
    name : str
        Topic name, e.g. ``/plan/scene``.
    type_name : str
        ``pkg/msg/Type``.
    qos : tuple of QosSpec
        The offered QoS profiles (one per publisher as rosbag2 records them).
    type_hash : str
        ``RIHS01_...`` type description hash (``""`` if unknown).
    message_count : int
        Messages written so far.
    """

    name: str
    type_name: str
    qos: tuple[QosSpec, ...]
    type_hash: str
    message_count: int = 0

    @property
    def latched(self) -> bool:
        """True if every offered profile is transient_local (what replay must offer)."""
        return bool(self.qos) and all(q.is_latched for q in self.qos)


@dataclass
class _Channel:
    record: TopicRecord
    channel_id: int
    qos_yaml: str
    latched: bool
    sequence: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


@dataclass
class _Stats:
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    per_topic: dict[str, int] = field(default_factory=dict)


class _UnbufferedSink:
    """File-like sink for ``mcap.writer.Writer``: unbuffered writes, position tracking, clear errors."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._file = open(path, "xb", buffering=0)
        except OSError as exc:
            raise BagError(f"cannot create bag file {path}: {exc.strerror or exc}") from exc
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        total = len(view)
        try:
            while view:
                written = self._file.write(view)
                if written is None or written <= 0:
                    raise OSError(f"write returned {written!r}")
                view = view[written:]
        except OSError as exc:
            raise BagError(f"cannot write bag file {self.path}: {exc.strerror or exc}") from exc
        self._pos += total
        return total

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here; the data is already in the OS."""

    def fsync(self) -> None:
        try:
            os.fsync(self._file.fileno())
        except OSError as exc:
            raise BagError(f"cannot sync bag file {self.path}: {exc.strerror or exc}") from exc

    def close(self) -> None:
        self._file.close()


def _open_sink(path: Path) -> _UnbufferedSink:
    """Open the storage file (a seam for tests that simulate a full disk)."""
    return _UnbufferedSink(path)


def write_metadata_yaml(bag_dir: Path, info: dict[str, Any]) -> None:
    """Atomically write ``metadata.yaml`` (``info`` is the ``rosbag2_bagfile_information`` mapping)."""
    target = bag_dir / "metadata.yaml"
    tmp = bag_dir / ".metadata.yaml.tmp"
    text = yaml_dump({"rosbag2_bagfile_information": info})
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, target)
    except OSError as exc:
        raise BagError(f"cannot write {target}: {exc.strerror or exc}") from exc


class BagWriter:
    """Write a rosbag2-layout MCAP bag.

    Parameters
    ----------
    path : str or Path
        The bag directory to create. It may exist only if empty.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Uncompressed chunk size in bytes at which a chunk is completed and written.
    flush_interval_s : float or None
        Complete the open chunk at the first write after this many seconds since the last completed
        chunk, bounding what a crash can lose; None disables time-based flushing.
    flush_latched : bool
        Complete the chunk right after every message on a latched topic (scene data is never lost).
    limits : BagLimits
        Disk bounds: a write that would pass them raises :class:`BagLimitError` and writes nothing (the bag
        stays complete and closable).

    Raises
    ------
    BagError
        If the directory exists and is not empty, or cannot be created or written.
    BagLimitError
        If the file system already has less free space than ``limits.min_free_bytes`` (nothing is created).

    Examples
    --------
    >>> with BagWriter(tmp / "plan_bag") as bag:                                    # doctest: +SKIP
    ...     bag.add_topic("/scene/forbidden", "sensor_msgs/msg/PointCloud2", latched=True)
    ...     bag.write_message("/scene/forbidden", cloud, time.time_ns())
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
        flush_interval_s: float | None = 1.0,
        flush_latched: bool = True,
        limits: BagLimits = UNBOUNDED,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        if flush_interval_s is not None and flush_interval_s < 0:
            raise ValueError(f"flush_interval_s must be >= 0 or None, got {flush_interval_s}")
        self.path = Path(path)
        self.compression = compression
        self.file_path = self.path / bag_file_name(self.path)
        self._flush_interval = flush_interval_s
        self._flush_latched = flush_latched
        self._lock = threading.RLock()
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, int] = {}
        self._stats = _Stats()
        self._closed = False
        self._failed: BagError | None = None
        self._custom_data: dict[str, str] = {}
        self._limits = limits
        self._written = 0  # bytes in the storage file when last looked
        self._pending = 0  # uncompressed bytes in the open chunk since then
        self._full: BagLimitError | None = None  # the free-space floor was reached

        limits.check_free(self.path)
        self._prepare_directory()
        self._sink = _open_sink(self.file_path)
        try:
            self._mcap = Writer(
                self._sink,  # type: ignore[arg-type]
                chunk_size=chunk_size,
                compression=_COMPRESSION[compression],
                enable_crcs=True,
            )
            self._mcap.start(profile="ros2", library=_LIBRARY)
            self._last_flush = time.monotonic()
            self._write_metadata()
        except BaseException:
            self._sink.close()
            raise

    # ------------------------------------------------------------------ set-up
    def _prepare_directory(self) -> None:
        path = self.path
        if path.exists() or path.is_symlink():
            if not path.is_dir():
                raise BagError(f"cannot create bag {path}: it exists and is not a directory")
            try:
                non_empty = any(path.iterdir())
            except OSError as exc:
                raise BagError(f"cannot create bag {path}: {exc.strerror or exc}") from exc
            if non_empty:
                raise BagError(f"cannot create bag {path}: directory exists and is not empty")
        else:
            try:
                path.mkdir(parents=True)
            except OSError as exc:
                raise BagError(f"cannot create bag directory {path}: {exc.strerror or exc}") from exc
        if not os.access(path, os.W_OK | os.X_OK):
            raise BagError(f"cannot create bag {path}: directory is not writable")

    # ------------------------------------------------------------------ state
    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""
        return self._closed

    @property
    def topics(self) -> dict[str, TopicRecord]:
        """The topics added so far, with their current message counts."""
        with self._lock:
            return {
                name: replace(ch.record, message_count=self._stats.per_topic.get(name, 0))
                for name, ch in self._channels.items()
            }

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._stats.count

    def _check_usable(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")
        if self._failed is not None:
            raise BagError(f"bag {self.path} is unusable after an earlier error: {self._failed}")

    def _guard(self, exc: BagError) -> BagError:
        self._failed = exc
        return exc

    # ------------------------------------------------------------------ topics
    def add_topic(
        self,
        name: str,
        type_name: str,
        latched: bool = False,
        *,
        qos: QosSpec | Sequence[QosSpec] | None = None,
        schema_text: str | None = None,
        schema_encoding: str = "ros2msg",
        type_hash: str | None = None,
    ) -> TopicRecord:
        """Declare a topic before writing to it.

        Parameters
        ----------
        name : str
            Topic name (absolute, e.g. ``/joint_states``).
        type_name : str
            ``pkg/msg/Type`` (``pkg/Type`` accepted).
        latched : bool
            Record the topic as reliable + transient_local (depth 1) instead of reliable + volatile
            (depth 10). Ignored when ``qos`` is given.
        qos : QosSpec or sequence of QosSpec, optional
            Explicit offered profile(s).
        schema_text, schema_encoding, type_hash : optional
            Use this definition instead of looking the type up in the ament index (e.g. when copying
            a bag whose types are not installed).

        Returns
        -------
        TopicRecord
            The recorded topic. Adding the same topic again with the same type returns it unchanged.

        Raises
        ------
        TypeNotFoundError
            If the type's definition cannot be found and ``schema_text`` is not given.
        BagError
            If the topic exists with another type, or the bag cannot be written.
        """
        canonical = normalize_type_name(type_name)
        if not name or not name.startswith("/"):
            raise ValueError(f"topic name must be absolute (start with '/'), got {name!r}")
        if qos is None:
            profiles: tuple[QosSpec, ...] = (QosSpec.latched() if latched else QosSpec.volatile(),)
        elif isinstance(qos, QosSpec):
            profiles = (qos,)
        else:
            profiles = tuple(qos)
        with self._lock:
            self._check_usable()
            existing = self._channels.get(name)
            if existing is not None:
                if existing.record.type_name != canonical:
                    raise BagError(
                        f"bag {self.path}: topic {name} already recorded as {existing.record.type_name}, "
                        f"not {canonical}"
                    )
                return existing.record
            if schema_text is None:
                schema = message_schema(canonical)
                schema_text, schema_encoding = schema.text, schema.encoding
                digest = schema.type_hash if type_hash is None else type_hash
            else:
                digest = type_hash or ""
            qos_yaml = dump_qos_profiles(profiles)
            try:
                schema_id = self._schemas.get(canonical)
                if schema_id is None:
                    schema_id = self._mcap.register_schema(
                        name=canonical, encoding=schema_encoding, data=schema_text.encode("utf-8")
                    )
                    self._schemas[canonical] = schema_id
                channel_id = self._mcap.register_channel(
                    topic=name,
                    message_encoding="cdr",
                    schema_id=schema_id,
                    metadata={"offered_qos_profiles": qos_yaml, "topic_type_hash": digest},
                )
            except BagError as exc:
                raise self._guard(exc) from None
            record = TopicRecord(name=name, type_name=canonical, qos=profiles, type_hash=digest)
            self._channels[name] = _Channel(
                record=record,
                channel_id=channel_id,
                qos_yaml=qos_yaml,
                latched=record.latched,
            )
            self._stats.per_topic.setdefault(name, 0)
            try:
                self._write_metadata()
            except BagError as exc:
                raise self._guard(exc) from None
            return record

    def add_recorded_topic(
        self, name: str, type_name: str, schema_encoding: str, schema_text: str, metadata: dict[str, str]
    ) -> TopicRecord:
        """Add a topic copied from another bag's MCAP schema and channel metadata (used by ``recover``).

        ``metadata`` is the channel's metadata map (``offered_qos_profiles``, ``topic_type_hash``).
        """
        try:
            profiles = tuple(parse_qos_profiles(metadata.get("offered_qos_profiles", "")))
        except ValueError:
            profiles = ()
        return self.add_topic(
            name,
            type_name,
            qos=profiles,
            schema_text=schema_text,
            schema_encoding=schema_encoding,
            type_hash=metadata.get("topic_type_hash", ""),
        )

    def set_custom_data(self, key: str, value: str) -> None:
        """Set a ``custom_data`` entry of ``metadata.yaml`` (strings only)."""
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError("custom_data keys and values must be strings")
        with self._lock:
            self._check_usable()
            self._custom_data[key] = value

    # ------------------------------------------------------------------ messages
    def write(
        self,
        topic: str,
        cdr_bytes: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int | None = None,
    ) -> None:
        """Write one serialized message.

        Parameters
        ----------
        topic : str
            A topic declared with :meth:`add_topic`.
        cdr_bytes : bytes
            The message as CDR (encapsulation header included), exact length.
        log_time_ns : int
            Receive/record time in nanoseconds since the epoch (rosbag2's ``recv_timestamp``).
        publish_time_ns : int, optional
            Publish time; defaults to ``log_time_ns``.
        sequence : int, optional
            Sequence number; defaults to a per-topic counter.

        Raises
        ------
        ValueError
            If the topic is unknown or the data is not CDR.
        BagError
            If the bag cannot be written (the writer is then unusable).
        """
        if not isinstance(cdr_bytes, bytes | bytearray | memoryview):
            raise TypeError(f"cdr_bytes must be bytes, got {type(cdr_bytes).__name__}")
        if len(cdr_bytes) < 4:
            raise ValueError(f"CDR message on {topic} is only {len(cdr_bytes)} bytes")
        if log_time_ns < 0:
            raise ValueError(f"log_time_ns must be >= 0, got {log_time_ns}")
        with self._lock:
            self._check_usable()
            channel = self._channels.get(topic)
            if channel is None:
                raise ValueError(f"bag {self.path}: unknown topic {topic!r}; call add_topic() first")
            seq = channel.sequence if sequence is None else sequence
            self._check_limits(len(cdr_bytes) + _MESSAGE_OVERHEAD)
            try:
                self._mcap.add_message(
                    channel_id=channel.channel_id,
                    log_time=int(log_time_ns),
                    data=bytes(cdr_bytes),
                    publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                    sequence=seq & 0xFFFFFFFF,
                )
            except BagError as exc:
                raise self._guard(exc) from None
            channel.sequence = seq + 1
            self._note_size(len(cdr_bytes) + _MESSAGE_OVERHEAD)
            stats = self._stats
            stats.count += 1
            stats.per_topic[topic] = stats.per_topic.get(topic, 0) + 1
            stats.first_ns = log_time_ns if stats.first_ns is None else min(stats.first_ns, log_time_ns)
            stats.last_ns = log_time_ns if stats.last_ns is None else max(stats.last_ns, log_time_ns)
            channel.first_ns = log_time_ns if channel.first_ns is None else min(channel.first_ns, log_time_ns)
            channel.last_ns = log_time_ns if channel.last_ns is None else max(channel.last_ns, log_time_ns)
            now = time.monotonic()
            if (self._flush_latched and channel.latched) or (
                self._flush_interval is not None and now - self._last_flush >= self._flush_interval
            ):
                self._flush_locked()

    def write_message(
        self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Serialize an rclpy message (exact CDR length, see :mod:`.cdr`) and write it.

        Raises
        ------
        ValueError
            If the message's type differs from the topic's recorded type.
        """
        channel = self._channels.get(topic)
        if channel is None:
            raise ValueError(f"bag {self.path}: unknown topic {topic!r}; call add_topic() first")
        actual = message_type_name(msg)
        if actual != channel.record.type_name:
            raise ValueError(f"topic {topic} records {channel.record.type_name}, got a {actual}")
        from .cdr import serialize_exact  # rclpy is needed only here

        self.write(topic, serialize_exact(msg), log_time_ns, publish_time_ns)

    def flush(self) -> None:
        """Complete the open chunk and hand it to the OS (it then survives a crash of this process)."""
        with self._lock:
            self._check_usable()
            self._flush_locked()

    def _flush_locked(self) -> None:
        try:
            self._mcap.flush()
        except BagError as exc:
            raise self._guard(exc) from None
        self._last_flush = time.monotonic()
        self._note_size(0)

    # ------------------------------------------------------------------ disk bounds
    def _check_limits(self, size: int) -> None:
        """Refuse a message of ``size`` bytes that could take the file past ``limits.max_bytes``, or any message
        once the file system fell below ``limits.min_free_bytes``."""
        if self._full is not None:
            raise self._full
        limit = self._limits.max_bytes
        if limit and self._written + self._pending + size > limit:
            raise BagLimitError(f"bag {self.path}: reached its size limit of {limit} bytes (max_bag_bytes); "
                                f"{self._stats.count} messages recorded")

    def _note_size(self, size: int) -> None:
        """After a write of ``size`` bytes: when a chunk reached the disk, look at the file system's free space
        (below the floor, the next write is refused)."""
        position = self._sink.tell()
        if position == self._written:
            self._pending += size
            return
        self._written, self._pending = position, 0
        try:
            self._limits.check_free(self.path)
        except BagLimitError as exc:
            self._full = exc

    # ------------------------------------------------------------------ metadata
    def _bag_info(self) -> dict[str, Any]:
        stats = self._stats
        start = stats.first_ns or 0
        duration = 0
        if stats.first_ns is not None and stats.last_ns is not None:
            duration = stats.last_ns - stats.first_ns
        topics = [
            {
                "topic_metadata": {
                    "name": ch.record.name,
                    "type": ch.record.type_name,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": qos_profile_dicts(ch.record.qos),
                    "type_description_hash": ch.record.type_hash,
                },
                "message_count": stats.per_topic.get(name, 0),
            }
            for name, ch in self._channels.items()
        ]
        file_name = self.file_path.name
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": stats.count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [file_name],
            "files": [
                {
                    "path": file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": stats.count,
                }
            ],
            "custom_data": dict(self._custom_data) or None,
            "ros_distro": ROS_DISTRO,
        }

    def _write_metadata(self) -> None:
        write_metadata_yaml(self.path, self._bag_info())

    # ------------------------------------------------------------------ closing
    def close(self) -> None:
        """Finish the MCAP file (summary, indexes, footer), sync it and write ``metadata.yaml``.

        Safe to call twice. After a write error it closes the file and writes what metadata it can;
        :func:`~incision_planner.bag.reader.recover` can then repair the file.

        Raises
        ------
        BagError
            If finishing or syncing fails.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._failed is not None:
                self._sink.close()
                return
            try:
                info = self._bag_info()
                self._mcap.add_metadata("rosbag2", {"serialized_metadata": yaml_dump(info)})
                self._mcap.finish()
                self._sink.fsync()
            except BagError as exc:
                self._failed = exc
                raise
            finally:
                self._sink.close()
            self._write_metadata()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort only
        sink = getattr(self, "_sink", None)
        if sink is not None and not getattr(self, "_closed", True):
            sink.close()
