"""Flight MCAP files: a vectorized writer and reader (zstd chunks, protobuf messages).

Layout (docs/ARCHITECTURE.md, "MCAP layout"): every message is one sample, its MCAP log time
is the sample time (ns since the UNIX epoch, UTC). Three kinds of topics:

* *vectors* — ``foxglove.Vector3`` (``/mag`` nT sensor frame, ``/gyro`` rad/s body frame);
* *tables* — a message type with named ``double`` fields built per topic with
  ``descriptor_pb2`` (``/orbit`` and every ``/estimate/*`` table); Foxglove and Rerun decode
  it from the FileDescriptorSet stored in the schema;
* *transforms* — ``foxglove.FrameTransform`` (``/estimate/attitude``).

Messages are written with a fixed protobuf layout (every field present, fixed64 wire type),
so a whole batch is serialized by numpy in one go, and read back the same way. The records
themselves are standard MCAP (chunk per channel with message indexes, a full summary with
chunk, attachment and metadata indexes and statistics); any MCAP reader opens the file.
Files from other writers are read too, through a slower per-message path.
"""

from __future__ import annotations

import io
import itertools
import os
import re
import struct
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from foxglove import messages as fgm
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.records import (
    Attachment as McapAttachment,
)
from mcap.records import (
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from estimator.astro.timescale import NS, parse_iso
from estimator.spacecraft import Spacecraft
from replay import __version__
from replay.formats.rawlogs import parse_spacecraft_toml

MAGIC = b"\x89MCAP0\r\n"
LIBRARY = f"flight-replay/{__version__}"
CHUNK_BYTES = 1 << 20  # uncompressed chunk target size
ZSTD_LEVEL = 3

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15

VECTOR3 = "foxglove.Vector3"
FRAME_TRANSFORM = "foxglove.FrameTransform"
TABLE_PACKAGE = "flight_replay"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_HDR = struct.Struct("<BQ")
_MSG_HEAD = [
    ("op", "u1"),
    ("length", "<u8"),
    ("channel", "<u2"),
    ("sequence", "<u4"),
    ("log_time", "<u8"),
    ("publish_time", "<u8"),
]
_MSG_HEAD_SIZE = 31  # opcode + length + channel + sequence + log_time + publish_time


_UNINDEXED = "no chunk index in the summary"


class McapFileError(ValueError):
    """A flight MCAP file that cannot be read (truncated, corrupt, or not a flight file)."""


# --------------------------------------------------------------------------------------
# Data classes returned by the reader
# --------------------------------------------------------------------------------------


@dataclass
class Table:
    """One topic's samples: ``t`` (``datetime64[ns]``, N) and named float64 columns (N,)."""

    t: np.ndarray
    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.t)

    def array(self, names: Sequence[str] | None = None) -> np.ndarray:
        """The columns ``names`` (all by default) stacked as an (N, k) array."""
        names = list(self.columns) if names is None else list(names)
        return np.column_stack([self.columns[n] for n in names]) if names else np.empty((0, 0))


@dataclass
class Vectors:
    """A ``foxglove.Vector3`` topic: ``t`` (N,) ``datetime64[ns]``, ``xyz`` (N, 3)."""

    t: np.ndarray
    xyz: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class OrbitSamples:
    """``/orbit``: Greenwich position ``r`` (N, 3) m and Earth-relative velocity ``v`` m/s."""

    t: np.ndarray
    r: np.ndarray
    v: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class Transforms:
    """A ``foxglove.FrameTransform`` topic: quaternions scalar first (w, x, y, z)."""

    t: np.ndarray
    q_wxyz: np.ndarray
    translation: np.ndarray
    parent: str
    child: str

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class AttachmentData:
    """An MCAP attachment (the original input files are kept this way)."""

    name: str
    media_type: str
    log_time_ns: int
    data: bytes


@dataclass
class Flight:
    """A flight MCAP file loaded into numpy arrays (see :func:`read_flight`).

    ``metadata`` maps each MCAP metadata record name to its dict; ``recovered`` is the number
    of messages kept from a truncated file (``None`` for a complete file) and ``warnings``
    says what was lost.
    """

    path: Path
    mag: Vectors | None = None
    gyro: Vectors | None = None
    orbit: OrbitSamples | None = None
    spacecraft: Spacecraft | None = None
    spacecraft_toml: str | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    tables: dict[str, Table] = field(default_factory=dict)
    vectors: dict[str, Vectors] = field(default_factory=dict)
    transforms: dict[str, Transforms] = field(default_factory=dict)
    attachments: list[AttachmentData] = field(default_factory=list)
    recovered: int | None = None
    warnings: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------------------
# Schemas and the fixed protobuf layout
# --------------------------------------------------------------------------------------


def _message_name(topic: str) -> str:
    parts = [p for p in re.split(r"[^A-Za-z0-9]+", topic) if p]
    name = "".join(p[:1].upper() + p[1:] for p in parts) or "Table"
    return name if name[0].isalpha() else "T" + name


def table_schema(topic: str, columns: Sequence[str]) -> tuple[str, bytes]:
    """(schema name, serialized FileDescriptorSet) of a table topic: one double per column."""
    for c in columns:
        if not _NAME.match(c):
            raise ValueError(f"table {topic}: column name {c!r} is not a valid identifier")
    if len(set(columns)) != len(columns):
        raise ValueError(f"table {topic}: duplicate column names in {list(columns)}")
    msg_name = _message_name(topic)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"{TABLE_PACKAGE}/{msg_name}.proto", package=TABLE_PACKAGE, syntax="proto3"
    )
    msg = fdp.message_type.add(name=msg_name)
    for number, name in enumerate(columns, start=1):
        msg.field.add(
            name=name,
            number=number,
            type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
            label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
        )
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp])
    return f"{TABLE_PACKAGE}.{msg_name}", fds.SerializeToString()


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _fixed_layout(n_fields: int) -> np.dtype:
    """Packed record dtype: MCAP message header + (tag, double) for fields 1..n_fields."""
    fields = list(_MSG_HEAD)
    for j in range(1, n_fields + 1):
        tag = _varint((j << 3) | 1)
        fields += [(f"tag{j}", f"S{len(tag)}"), (f"v{j}", "<f8")]
    return np.dtype(fields)


def _fixed_records(
    channel: int, t_ns: np.ndarray, values: np.ndarray, seq0: int
) -> tuple[np.ndarray, int]:
    """Serialized message records (a structured array) for rows of ``values`` (N, k)."""
    n, k = values.shape
    dt = _fixed_layout(k)
    rec = np.empty(n, dtype=dt)
    rec["op"] = OP_MESSAGE
    rec["length"] = dt.itemsize - 9
    rec["channel"] = channel
    rec["sequence"] = (seq0 + np.arange(n)) & 0xFFFFFFFF
    rec["log_time"] = t_ns
    rec["publish_time"] = t_ns
    for j in range(1, k + 1):
        rec[f"tag{j}"] = _varint((j << 3) | 1)
        rec[f"v{j}"] = values[:, j - 1]
    return rec, dt.itemsize


def _message_class(schema_name: str, data: bytes):
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fdp in fds.file:
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _double_fields(schema_name: str, data: bytes) -> list[tuple[int, str]] | None:
    """(number, name) of every field if the message has only double fields, else None."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    short = schema_name.rsplit(".", 1)[-1]
    package = schema_name.rsplit(".", 1)[0] if "." in schema_name else ""
    for fdp in fds.file:
        if fdp.package != package:
            continue
        for m in fdp.message_type:
            if m.name == short:
                if all(f.type == descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE for f in m.field):
                    return sorted((f.number, f.name) for f in m.field)
                return None
    return None


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------


def _as_ns(t) -> np.ndarray:
    t = np.asarray(t)
    if np.issubdtype(t.dtype, np.datetime64):
        return t.astype(NS).view("int64")
    return t.astype("int64")


class _ChannelState:
    def __init__(self, cid: int, topic: str, kind: str, layout: tuple[str, ...] | None) -> None:
        self.id = cid
        self.topic = topic
        self.kind = kind
        self.layout = layout
        self.pending: list[np.ndarray] = []  # raw record bytes as uint8 arrays
        self.pending_times: list[np.ndarray] = []
        self.pending_sizes: list[np.ndarray] = []
        self.pending_bytes = 0
        self.count = 0
        self.last_t: int | None = None


class FlightWriter:
    """Write a flight MCAP file: temporary name in the same directory, renamed on success.

    Use as a context manager; an exception inside the block deletes the temporary file and
    leaves no output. ``path`` must not exist unless ``force``. Times are ``datetime64[ns]``
    (or int64 ns since the UNIX epoch) and must not decrease within a topic.
    """

    def __init__(self, path: str | os.PathLike, force: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not force:
            raise FileExistsError(f"{self.path} exists (use --force to overwrite)")
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"{self.path.parent}: output directory does not exist")
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._f: io.BufferedWriter | None = None
        self._schemas: dict[tuple[str, bytes], Schema] = {}
        self._channels: dict[str, _ChannelState] = {}
        self._channel_records: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._message_count = 0
        self._t_min: int | None = None
        self._t_max: int | None = None

    # context manager ---------------------------------------------------------------
    def __enter__(self) -> FlightWriter:
        self._f = open(self._tmp, "wb")  # closed in __exit__
        self._f.write(MAGIC)
        self._write_record(Header(profile="", library=LIBRARY))
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self._f is not None
        try:
            if exc_type is None:
                self._finish()
        finally:
            self._f.close()
            if exc_type is None:
                os.replace(self._tmp, self.path)
            else:
                self._tmp.unlink(missing_ok=True)

    # records -----------------------------------------------------------------------
    def _write_record(self, record) -> tuple[int, int]:
        assert self._f is not None, "use FlightWriter as a context manager"
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        offset = self._f.tell()
        self._f.write(data)
        return offset, len(data)

    def _schema_id(self, name: str, data: bytes) -> int:
        key = (name, data)
        if key not in self._schemas:
            schema = Schema(id=len(self._schemas) + 1, name=name, encoding="protobuf", data=data)
            self._schemas[key] = schema
            self._write_record(schema)
        return self._schemas[key].id

    def _channel(
        self,
        topic: str,
        kind: str,
        schema_name: str,
        schema_data: bytes,
        layout: tuple[str, ...] | None = None,
        metadata: dict[str, str] | None = None,
    ) -> _ChannelState:
        ch = self._channels.get(topic)
        if ch is not None:
            if ch.kind != kind or ch.layout != layout:
                raise ValueError(f"topic {topic} already written with another message type")
            return ch
        sid = self._schema_id(schema_name, schema_data)
        ch = _ChannelState(len(self._channels) + 1, topic, kind, layout)
        record = Channel(
            id=ch.id,
            topic=topic,
            message_encoding="protobuf",
            schema_id=sid,
            metadata=metadata or {},
        )
        self._channels[topic] = ch
        self._channel_records.append(record)
        self._write_record(record)
        return ch

    def _check_times(self, ch: _ChannelState, t_ns: np.ndarray) -> None:
        if len(t_ns) == 0:
            return
        if np.any(np.diff(t_ns) < 0) or (ch.last_t is not None and t_ns[0] < ch.last_t):
            raise ValueError(f"topic {ch.topic}: time stamps must not decrease")
        if t_ns[0] < 0:
            raise ValueError(f"topic {ch.topic}: time stamps before 1970 cannot be stored")
        ch.last_t = int(t_ns[-1])
        lo, hi = int(t_ns[0]), int(t_ns[-1])
        self._t_min = lo if self._t_min is None else min(self._t_min, lo)
        self._t_max = hi if self._t_max is None else max(self._t_max, hi)

    def _append(
        self, ch: _ChannelState, t_ns: np.ndarray, raw: np.ndarray, sizes: np.ndarray
    ) -> None:
        """Queue serialized records (uint8 ``raw``, record byte sizes) and flush full chunks."""
        ch.pending.append(raw)
        ch.pending_times.append(t_ns)
        ch.pending_sizes.append(sizes)
        ch.pending_bytes += raw.size
        ch.count += len(t_ns)
        self._message_count += len(t_ns)
        if ch.pending_bytes >= CHUNK_BYTES:
            self._flush(ch, final=False)

    def _flush(self, ch: _ChannelState, final: bool) -> None:
        if not ch.pending:
            return
        raw = np.concatenate(ch.pending) if len(ch.pending) > 1 else ch.pending[0]
        times = np.concatenate(ch.pending_times)
        sizes = np.concatenate(ch.pending_sizes)
        ends = np.cumsum(sizes)
        starts = ends - sizes
        group = starts // CHUNK_BYTES
        bounds = [0, *(np.flatnonzero(np.diff(group)) + 1).tolist(), len(sizes)]
        n_chunks = len(bounds) - 1
        if not final and ends[-1] - starts[bounds[-2]] < CHUNK_BYTES:
            n_chunks -= 1  # keep the last, partial chunk pending
        for a, b in itertools.pairwise(bounds[: n_chunks + 1]):
            self._write_chunk(ch, times[a:b], raw[starts[a] : ends[b - 1]], starts[a:b] - starts[a])
        a = bounds[n_chunks]
        rest = len(sizes) - a
        ch.pending = [raw[starts[a] :]] if rest else []
        ch.pending_times = [times[a:]] if rest else []
        ch.pending_sizes = [sizes[a:]] if rest else []
        ch.pending_bytes = int(ends[-1] - starts[a]) if rest else 0

    def _write_chunk(
        self, ch: _ChannelState, times: np.ndarray, records: np.ndarray, offsets: np.ndarray
    ) -> None:
        assert self._f is not None
        data = records.tobytes()
        compressed = self._zstd.compress(data)
        t0, t1 = int(times.min()), int(times.max())
        head = struct.pack("<QQQI", t0, t1, len(data), zlib.crc32(data))
        head += struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", len(compressed))
        chunk_offset = self._f.tell()
        self._f.write(_HDR.pack(OP_CHUNK, len(head) + len(compressed)))
        self._f.write(head)
        self._f.write(compressed)
        chunk_length = self._f.tell() - chunk_offset
        index = np.empty(len(times), dtype=[("t", "<u8"), ("o", "<u8")])
        index["t"] = times
        index["o"] = offsets
        body = struct.pack("<HI", ch.id, index.nbytes) + index.tobytes()
        mi_offset = self._f.tell()
        self._f.write(_HDR.pack(OP_MESSAGE_INDEX, len(body)))
        self._f.write(body)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_length,
                message_index_offsets={ch.id: mi_offset},
                message_index_length=self._f.tell() - mi_offset,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )

    def _add_fixed(
        self,
        topic: str,
        kind: str,
        schema: tuple[str, bytes],
        layout: tuple[str, ...],
        t,
        values: np.ndarray,
    ) -> None:
        t_ns = _as_ns(t)
        values = np.asarray(values, dtype="<f8").reshape(len(t_ns), len(layout))
        ch = self._channel(topic, kind, schema[0], schema[1], layout)
        self._check_times(ch, t_ns)
        if len(t_ns) == 0:
            return
        rec, size = _fixed_records(ch.id, t_ns, values, ch.count)
        self._append(ch, t_ns, rec.view("u1"), np.full(len(t_ns), size, dtype=np.int64))

    # public API --------------------------------------------------------------------
    def add_vectors(self, topic: str, t, xyz) -> None:
        """``foxglove.Vector3`` messages (one per row of ``xyz`` (N, 3)) at times ``t``."""
        s = fgm.Vector3.get_schema()
        self._add_fixed(topic, "vectors", (s.name, s.data), ("x", "y", "z"), t, xyz)

    def add_table(self, topic: str, t, columns: dict[str, np.ndarray]) -> None:
        """A table topic: one message per time, one double field per column (order kept)."""
        names = tuple(columns)
        schema = table_schema(topic, names)
        values = np.column_stack([np.asarray(columns[c], dtype=float) for c in names])
        self._add_fixed(topic, "table", schema, names, t, values)

    def add_frame_transforms(
        self,
        topic: str,
        t,
        q_wxyz,
        parent: str,
        child: str,
        translation=None,
    ) -> None:
        """``foxglove.FrameTransform`` messages (rotation ``q_wxyz`` (N, 4) scalar first)."""
        t_ns = _as_ns(t)
        q = np.asarray(q_wxyz, dtype=float).reshape(len(t_ns), 4)
        tr = np.zeros((len(t_ns), 3)) if translation is None else np.asarray(translation, float)
        tr = tr.reshape(len(t_ns), 3)
        s = fgm.FrameTransform.get_schema()
        ch = self._channel(topic, "transforms", s.name, s.data, (parent, child))
        self._check_times(ch, t_ns)
        if len(t_ns) == 0:
            return
        payloads = [
            fgm.FrameTransform(
                timestamp=fgm.Timestamp(sec=int(ns // 10**9), nsec=int(ns % 10**9)),
                parent_frame_id=parent,
                child_frame_id=child,
                translation=fgm.Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                rotation=fgm.Quaternion(x=float(b[1]), y=float(b[2]), z=float(b[3]), w=float(b[0])),
            ).encode()
            for ns, a, b in zip(t_ns.tolist(), tr, q, strict=True)
        ]
        self._add_payloads(ch, t_ns, payloads)

    def _add_payloads(self, ch: _ChannelState, t_ns: np.ndarray, payloads: list[bytes]) -> None:
        """Queue arbitrary payloads on a registered channel (transforms, foreign copies)."""
        head = struct.Struct("<BQHIQQ")
        parts = [
            head.pack(OP_MESSAGE, 22 + len(p), ch.id, (ch.count + i) & 0xFFFFFFFF, tn, tn) + p
            for i, (tn, p) in enumerate(zip(t_ns.tolist(), payloads, strict=True))
        ]
        sizes = np.fromiter((len(p) for p in parts), dtype=np.int64, count=len(parts))
        raw = np.frombuffer(b"".join(parts), dtype=np.uint8)
        self._append(ch, t_ns, raw, sizes)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (string keys and values)."""
        data = {str(k): str(v) for k, v in data.items()}
        offset, length = self._write_record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(
        self, name: str, data: bytes, media_type: str = "application/octet-stream", log_time_ns=0
    ) -> None:
        """An MCAP attachment (e.g. an original input file, byte for byte)."""
        assert self._f is not None, "use FlightWriter as a context manager"
        log_time = int(_as_ns(np.asarray(log_time_ns)))
        head = struct.pack("<QQ", log_time, log_time)
        for text in (name, media_type):
            raw = text.encode()
            head += struct.pack("<I", len(raw)) + raw
        head += struct.pack("<Q", len(data))
        crc = zlib.crc32(data, zlib.crc32(head))
        offset = self._f.tell()
        self._f.write(_HDR.pack(OP_ATTACHMENT, len(head) + len(data) + 4) + head)
        self._f.write(data)
        self._f.write(struct.pack("<I", crc))
        length = self._f.tell() - offset
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                log_time=log_time,
                create_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    def copy_from(
        self,
        path: str | os.PathLike,
        exclude_topics: Iterable[str] = (),
        metadata: bool = True,
        attachments: bool = True,
    ) -> None:
        """Copy every message, metadata record and attachment of another MCAP file.

        Topics in ``exclude_topics`` (and metadata names equal to them) are left out, so that
        ``replay estimate`` can replace earlier results.
        """
        excluded = set(exclude_topics)
        src = _Source(Path(path))
        for cid, channel in src.channels.items():
            if channel.topic in excluded:
                continue
            schema = src.schemas.get(channel.schema_id)
            if schema is None:
                raise McapFileError(f"{path}: channel {channel.topic} has no schema")
            raw = src.channel_messages([cid], None, None)[cid]
            kind, layout = _kind_of(schema, raw)
            ch = self._channel(channel.topic, kind, schema.name, schema.data, layout)
            if len(raw.t_ns) == 0:
                continue
            self._check_times(ch, raw.t_ns)
            if raw.fixed is not None:
                width = raw.fixed.shape[1]
                rec = np.empty(len(raw.t_ns), dtype=_MSG_HEAD + [("data", f"V{width}")])
                rec["op"] = OP_MESSAGE
                rec["length"] = 22 + width
                rec["channel"] = ch.id
                rec["sequence"] = (ch.count + np.arange(len(raw.t_ns))) & 0xFFFFFFFF
                rec["log_time"] = raw.t_ns
                rec["publish_time"] = raw.t_ns
                rec["data"] = raw.fixed.view(f"V{width}").ravel()
                sizes = np.full(len(raw.t_ns), rec.dtype.itemsize, dtype=np.int64)
                self._append(ch, raw.t_ns, rec.view("u1"), sizes)
            else:
                self._add_payloads(ch, raw.t_ns, raw.payloads)
        if metadata:
            for name, data in src.metadata().items():
                if name not in excluded:
                    self.add_metadata(name, data)
        if attachments:
            for a in src.attachments():
                self.add_attachment(a.name, a.data, a.media_type, a.log_time_ns)

    def _finish(self) -> None:
        assert self._f is not None
        for ch in self._channels.values():
            self._flush(ch, final=True)
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._f.tell()
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: Iterable) -> None:
            start = builder.count
            n = 0
            for r in records:
                r.write(builder)
                n += 1
            if n:
                offsets.append(SummaryOffset(opcode, summary_start + start, builder.count - start))

        group(OP_SCHEMA, self._schemas.values())
        group(OP_CHANNEL, self._channel_records)
        stats = Statistics(
            message_count=self._message_count,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min or 0,
            message_end_time=self._t_max or 0,
            channel_message_counts={ch.id: ch.count for ch in self._channels.values()},
        )
        group(OP_STATISTICS, [stats])
        group(OP_CHUNK_INDEX, self._chunk_indexes)
        group(OP_ATTACHMENT_INDEX, self._attachment_indexes)
        group(OP_METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for o in offsets:
            o.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start), crc
        )
        self._f.write(summary)
        self._write_record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        self._f.write(MAGIC)


def write_flight(
    path: str | os.PathLike,
    *,
    mag: Vectors,
    orbit: OrbitSamples,
    gyro: Vectors | None = None,
    metadata: dict[str, dict[str, str]] | None = None,
    attachments: Sequence[AttachmentData] = (),
    force: bool = False,
) -> Path:
    """Write an ingest flight file (``/mag``, ``/gyro``, ``/orbit``, metadata, attachments)."""
    with FlightWriter(path, force=force) as w:
        w.add_vectors("/mag", mag.t, mag.xyz)
        if gyro is not None:
            w.add_vectors("/gyro", gyro.t, gyro.xyz)
        w.add_table("/orbit", orbit.t, orbit_columns(orbit))
        for name, data in (metadata or {}).items():
            w.add_metadata(name, data)
        for a in attachments:
            w.add_attachment(a.name, a.data, a.media_type, a.log_time_ns)
    return Path(path)


def orbit_columns(orbit: OrbitSamples) -> dict[str, np.ndarray]:
    """The ``/orbit`` table columns: x y z (m), vx vy vz (m/s), Greenwich."""
    r, v = np.asarray(orbit.r, float), np.asarray(orbit.v, float)
    return {
        "x": r[:, 0],
        "y": r[:, 1],
        "z": r[:, 2],
        "vx": v[:, 0],
        "vy": v[:, 1],
        "vz": v[:, 2],
    }


# --------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------


@dataclass
class _Raw:
    """One channel's messages: log times and payloads (fixed (N, w) uint8 or a list)."""

    t_ns: np.ndarray
    fixed: np.ndarray | None
    payloads: list[bytes] | None

    def __len__(self) -> int:
        return len(self.t_ns)


def _kind_of(schema: Schema, raw: _Raw) -> tuple[str, tuple[str, ...] | None]:
    if schema.name == VECTOR3:
        return "vectors", ("x", "y", "z")
    if schema.name == FRAME_TRANSFORM:
        if len(raw):
            msg = _decode_transforms(schema, raw, first_only=True)
            return "transforms", (msg.parent, msg.child)
        return "transforms", ("", "")
    fields = _double_fields(schema.name, schema.data)
    if fields is not None:
        return "table", tuple(name for _, name in fields)
    return "other", None


def _parse_records(buf: memoryview, base: int = 0) -> Iterable[tuple[int, int, int]]:
    """(opcode, content offset, content length) of each complete record in ``buf``."""
    pos, n = base, len(buf)
    while pos + 9 <= n:
        op, length = _HDR.unpack_from(buf, pos)
        if pos + 9 + length > n:
            return
        yield op, pos + 9, length
        pos += 9 + length


def _split_messages(
    data: bytes, wanted: set[int] | None
) -> dict[int, tuple[list[np.ndarray], list[np.ndarray] | None, list[bytes] | None]]:
    """Messages of one decompressed chunk grouped by channel, vectorized when uniform."""
    out: dict[int, Any] = {}
    if len(data) >= 9:
        op, length = _HDR.unpack_from(data, 0)
        size = 9 + length
        if op == OP_MESSAGE and length >= 22 and len(data) % size == 0:
            dt = np.dtype(_MSG_HEAD + [("data", f"V{length - 22}")])
            rec = np.frombuffer(data, dtype=dt)
            if (rec["op"] == OP_MESSAGE).all() and (rec["length"] == length).all():
                channels = rec["channel"]
                c0 = int(channels[0])
                if (channels == c0).all():
                    if wanted is None or c0 in wanted:
                        u8 = np.frombuffer(data, dtype=np.uint8).reshape(len(rec), size)
                        payload = np.ascontiguousarray(u8[:, _MSG_HEAD_SIZE:])
                        out[c0] = ([rec["log_time"].astype(np.int64)], [payload], None)
                    return out
    # generic path: any mix of records and channels
    mv = memoryview(data)
    per: dict[int, tuple[list[int], list[bytes]]] = {}
    for op, start, length in _parse_records(mv):
        if op != OP_MESSAGE:
            continue
        cid, _, log_time, _ = struct.unpack_from("<HIQQ", mv, start)
        if wanted is not None and cid not in wanted:
            continue
        times, payloads = per.setdefault(cid, ([], []))
        times.append(log_time)
        payloads.append(bytes(mv[start + 22 : start + length]))
    for cid, (times, payloads) in per.items():
        out[cid] = ([np.array(times, dtype=np.int64)], None, payloads)
    return out


class _Source:
    """Low-level access to one MCAP file: summary, chunk selection, raw message payloads."""

    def __init__(self, path: Path, recover: bool = False) -> None:
        self.path = path
        self.recover = recover
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunk_indexes: list[ChunkIndex] = []
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.truncated: str | None = None
        self._scan: dict[str, Any] | None = None
        try:
            self._data = path.read_bytes() if recover else None
            with open(path, "rb") as f:
                self._size = os.fstat(f.fileno()).st_size
                if self._size < 8 or f.read(8) != MAGIC:
                    raise McapFileError(f"{path}: not an MCAP file (bad magic bytes)")
                problem = self._read_summary(f)
        except FileNotFoundError as exc:
            raise McapFileError(f"{path}: no such file") from exc
        if problem == _UNINDEXED:
            self._scan_file()  # a complete file without chunk indexes: read it in order
        elif problem is not None:
            if not recover:
                raise McapFileError(
                    f"{path}: truncated or corrupt MCAP file ({problem}); "
                    "use --recover (recover=True) to keep the messages before the cut"
                )
            self.truncated = problem
            self._scan_file()

    # summary -----------------------------------------------------------------------
    def _read_summary(self, f) -> str | None:
        if self._size < 8 + 9 + 20 + 8:
            return "file too short"
        f.seek(self._size - 8 - 29)
        tail = f.read(37)
        if tail[-8:] != MAGIC:
            return "no closing magic bytes: the file was cut or not finished"
        op, length, summary_start, _, _ = struct.unpack("<BQQQI", tail[:29])
        if op != OP_FOOTER or length != 20:
            return "no footer record"
        if summary_start == 0:
            return "no summary section"
        f.seek(summary_start)
        summary = f.read(self._size - 37 - summary_start)
        mv = memoryview(summary)
        for op, start, length in _parse_records(mv):
            stream = ReadDataStream(io.BytesIO(mv[start : start + length]))
            if op == OP_SCHEMA:
                s = Schema.read(stream)
                self.schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = Channel.read(stream)
                self.channels[c.id] = c
            elif op == OP_CHUNK_INDEX:
                self.chunk_indexes.append(ChunkIndex.read(stream))
            elif op == OP_ATTACHMENT_INDEX:
                self.attachment_indexes.append(AttachmentIndex.read(stream))
            elif op == OP_METADATA_INDEX:
                self.metadata_indexes.append(MetadataIndex.read(stream))
        if self.channels and not self.chunk_indexes:
            return _UNINDEXED
        return None

    # scanning (truncated files) ----------------------------------------------------
    def _scan_file(self) -> None:
        """Walk the records from the start, keeping complete ones and the readable part of a
        chunk that was cut."""
        if self._data is None:
            self._data = self.path.read_bytes()
        mv = memoryview(self._data)
        chunks: list[bytes] = []
        loose = bytearray()  # message records outside chunks (unchunked files)
        metadata: dict[str, dict[str, str]] = {}
        attachments: list[AttachmentData] = []
        pos = 8
        for op, start, length in _parse_records(mv, 8):
            pos = start + length
            body = mv[start : start + length]
            stream = ReadDataStream(io.BytesIO(body))
            if op == OP_SCHEMA:
                s = Schema.read(stream)
                self.schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = Channel.read(stream)
                self.channels[c.id] = c
            elif op == OP_CHUNK:
                chunks.append(_decompress_chunk(bytes(body), self.path))
                self._register_inline(chunks[-1])
            elif op == OP_MESSAGE:
                loose += mv[start - 9 : start + length]
            elif op == OP_METADATA:
                m = Metadata.read(stream)
                metadata[m.name] = dict(m.metadata)
            elif op == OP_ATTACHMENT:
                a = McapAttachment.read(stream)
                attachments.append(AttachmentData(a.name, a.media_type, a.log_time, a.data))
            elif op == OP_DATA_END:
                break
        lost_bytes = len(self._data) - pos
        partial = b""
        if lost_bytes > 9:
            op, _ = _HDR.unpack_from(mv, pos)
            if op == OP_CHUNK:
                partial = _partial_chunk(bytes(mv[pos + 9 :]))
        if partial:
            self._register_inline(partial)
            # keep only complete message records of the cut chunk
            end = 0
            for _, start, length in _parse_records(memoryview(partial)):
                end = start + length
            chunks.append(partial[:end])
        if loose:
            chunks.append(bytes(loose))
        self._scan = {"chunks": chunks, "metadata": metadata, "attachments": attachments}

    def _register_inline(self, data: bytes) -> None:
        """Schemas and channels written inside a chunk (other writers do that)."""
        if len(data) < 9 or data[0] == OP_MESSAGE:
            return
        mv = memoryview(data)
        for op, start, length in _parse_records(mv):
            if op in (OP_SCHEMA, OP_CHANNEL):
                stream = ReadDataStream(io.BytesIO(mv[start : start + length]))
                if op == OP_SCHEMA:
                    schema = Schema.read(stream)
                    self.schemas[schema.id] = schema
                else:
                    channel = Channel.read(stream)
                    self.channels[channel.id] = channel

    # messages ----------------------------------------------------------------------
    def topic_ids(self, topics: Iterable[str] | None) -> dict[str, int]:
        ids = {c.topic: cid for cid, c in self.channels.items()}
        if topics is None:
            return ids
        return {t: ids[t] for t in topics if t in ids}

    def channel_messages(
        self, channel_ids: Iterable[int], start: int | None, end: int | None
    ) -> dict[int, _Raw]:
        wanted = set(channel_ids)
        parts: dict[int, list] = {cid: [] for cid in wanted}
        if self._scan is not None:
            datas: Iterable[bytes] = self._scan["chunks"]
        else:
            datas = self._selected_chunks(wanted, start, end)
        for data in datas:
            for cid, item in _split_messages(data, wanted).items():
                parts[cid].append(item)
        out = {}
        for cid, items in parts.items():
            out[cid] = _merge(items, start, end)
        return out

    def _selected_chunks(self, wanted: set[int], start: int | None, end: int | None):
        chosen = [
            ci
            for ci in self.chunk_indexes
            if (not ci.message_index_offsets or wanted & set(ci.message_index_offsets))
            and (start is None or ci.message_end_time >= start)
            and (end is None or ci.message_start_time <= end)
        ]
        chosen.sort(key=lambda ci: ci.chunk_start_offset)
        with open(self.path, "rb") as f:
            for ci in chosen:
                f.seek(ci.chunk_start_offset)
                record = f.read(ci.chunk_length)
                if len(record) < ci.chunk_length:
                    raise McapFileError(f"{self.path}: chunk at byte {ci.chunk_start_offset} cut")
                yield _decompress_chunk(record[9:], self.path)

    def metadata(self) -> dict[str, dict[str, str]]:
        if self._scan is not None:
            return self._scan["metadata"]
        out = {}
        with open(self.path, "rb") as f:
            for mi in self.metadata_indexes:
                f.seek(mi.offset + 9)
                m = Metadata.read(ReadDataStream(io.BytesIO(f.read(mi.length - 9))))
                out[m.name] = dict(m.metadata)
        return out

    def attachments(self) -> list[AttachmentData]:
        if self._scan is not None:
            return self._scan["attachments"]
        out = []
        with open(self.path, "rb") as f:
            for ai in self.attachment_indexes:
                f.seek(ai.offset + 9)
                a = McapAttachment.read(ReadDataStream(io.BytesIO(f.read(ai.length - 9))))
                out.append(AttachmentData(a.name, a.media_type, a.log_time, a.data))
        return out


def _decompress_chunk(body: bytes, path: Path) -> bytes:
    """Uncompressed records of a chunk record's content."""
    _, _, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
    compression = body[32 : 32 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    payload = body[40 + clen : 40 + clen + rlen]
    if compression == "":
        data = bytes(payload)
    elif compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(payload, max_output_size=usize)
    elif compression == "lz4":
        import lz4.frame  # type: ignore[import-not-found]

        data = lz4.frame.decompress(payload)
    else:
        raise McapFileError(f"{path}: unsupported chunk compression {compression!r}")
    if crc and zlib.crc32(data) != crc:
        raise McapFileError(f"{path}: chunk CRC mismatch (corrupt file)")
    return data


def _partial_chunk(body: bytes) -> bytes:
    """What can be decompressed of a chunk whose end was cut off."""
    if len(body) < 44:
        return b""
    clen = struct.unpack_from("<I", body, 28)[0]
    compression = body[32 : 32 + clen]
    payload = body[40 + clen :]
    if compression != b"zstd":
        return bytes(payload) if compression == b"" else b""
    out = io.BytesIO()
    try:
        dobj = zstandard.ZstdDecompressor().decompressobj()
        out.write(dobj.decompress(payload))
    except zstandard.ZstdError:
        pass
    return out.getvalue()


def _merge(items: list, start: int | None, end: int | None) -> _Raw:
    if not items:
        return _Raw(np.empty(0, np.int64), np.empty((0, 0), np.uint8), None)
    times = np.concatenate([np.concatenate(i[0]) for i in items])
    fixed_all = all(i[1] is not None for i in items)
    widths = {i[1][0].shape[1] for i in items if i[1] is not None}
    if fixed_all and len(widths) == 1:
        fixed = np.concatenate([np.concatenate(i[1]) for i in items])
        payloads = None
    else:
        fixed = None
        payloads = []
        for i in items:
            if i[1] is not None:
                payloads += [bytes(row) for block in i[1] for row in block]
            else:
                payloads += i[2]
    order = np.argsort(times, kind="stable")
    if np.any(order != np.arange(len(order))):
        times = times[order]
        fixed = fixed[order] if fixed is not None else None
        payloads = [payloads[k] for k in order] if payloads is not None else None
    keep = np.ones(len(times), bool)
    if start is not None:
        keep &= times >= start
    if end is not None:
        keep &= times <= end
    if not keep.all():
        times = times[keep]
        fixed = fixed[keep] if fixed is not None else None
        payloads = [p for p, k in zip(payloads, keep, strict=True) if k] if payloads else payloads
    return _Raw(times, fixed, payloads)


def _decode_doubles(schema: Schema, raw: _Raw) -> dict[str, np.ndarray]:
    """Columns of an all-double message type; numpy on the fixed layout, else protobuf."""
    fields = _double_fields(schema.name, schema.data) or []
    n = len(raw)
    if raw.fixed is not None and n:
        expected = b"".join(_varint((num << 3) | 1) + b"\0" * 8 for num, _ in fields)
        width = raw.fixed.shape[1]
        if width == len(expected):
            dtype = []
            for num, name in fields:
                dtype += [(f"tag{num}", f"S{len(_varint((num << 3) | 1))}"), (name, "<f8")]
            rec = raw.fixed.reshape(-1).view(np.dtype(dtype))
            if all((rec[f"tag{num}"] == _varint((num << 3) | 1)).all() for num, _ in fields):
                return {name: rec[name].astype(float) for _, name in fields}
    cls = _message_class(schema.name, schema.data)
    payloads = raw.payloads if raw.payloads is not None else [bytes(r) for r in raw.fixed]
    cols = {name: np.empty(n) for _, name in fields}
    for k, p in enumerate(payloads):
        msg = cls.FromString(p)
        for _, name in fields:
            cols[name][k] = getattr(msg, name)
    return cols


def _decode_transforms(schema: Schema, raw: _Raw, first_only: bool = False) -> Transforms:
    cls = _message_class(schema.name, schema.data)
    payloads = raw.payloads if raw.payloads is not None else [bytes(r) for r in raw.fixed]
    if first_only:
        payloads = payloads[:1]
    n = len(payloads)
    q = np.empty((n, 4))
    tr = np.empty((n, 3))
    parent = child = ""
    for k, p in enumerate(payloads):
        m = cls.FromString(p)
        q[k] = (m.rotation.w, m.rotation.x, m.rotation.y, m.rotation.z)
        tr[k] = (m.translation.x, m.translation.y, m.translation.z)
        parent, child = m.parent_frame_id, m.child_frame_id
    return Transforms(raw.t_ns[:n].view(NS), q, tr, parent, child)


def _time_ns(t) -> int | None:
    if t is None:
        return None
    if isinstance(t, str):
        return int(parse_iso(t).astype("int64"))
    return int(np.datetime64(t, "ns").astype("int64"))


def read_flight(
    path: str | os.PathLike,
    topics: Iterable[str] | None = None,
    start=None,
    end=None,
    recover: bool = False,
) -> Flight:
    """Load a flight MCAP file into numpy arrays.

    ``topics`` limits the topics read (``None``: all); ``start``/``end`` (``datetime64`` or
    ISO strings, inclusive) limit the time range. Only the chunks that hold the wanted topics
    and overlap the range are read and decompressed. A truncated file raises
    :class:`McapFileError` naming it, unless ``recover``: then the messages before the cut
    are kept, ``Flight.recovered`` holds their number and ``Flight.warnings`` says so.
    """
    path = Path(path)
    src = _Source(path, recover=recover)
    ids = src.topic_ids(topics)
    raws = src.channel_messages(ids.values(), _time_ns(start), _time_ns(end))
    flight = Flight(path=path, metadata=src.metadata(), attachments=src.attachments())
    total = 0
    for topic, cid in ids.items():
        raw = raws[cid]
        total += len(raw)
        schema = src.schemas.get(src.channels[cid].schema_id)
        if schema is None:
            continue
        t = raw.t_ns.view(NS)
        if schema.name == VECTOR3:
            cols = _decode_doubles(schema, raw)
            flight.vectors[topic] = Vectors(t, np.column_stack([cols["x"], cols["y"], cols["z"]]))
        elif schema.name == FRAME_TRANSFORM:
            flight.transforms[topic] = _decode_transforms(schema, raw)
        elif _double_fields(schema.name, schema.data) is not None:
            flight.tables[topic] = Table(t, _decode_doubles(schema, raw))
    flight.mag = flight.vectors.get("/mag")
    flight.gyro = flight.vectors.get("/gyro")
    orbit = flight.tables.get("/orbit")
    if orbit is not None:
        missing = {"x", "y", "z", "vx", "vy", "vz"} - set(orbit.columns)
        if missing:
            raise McapFileError(f"{path}: /orbit lacks the fields {', '.join(sorted(missing))}")
        flight.orbit = OrbitSamples(
            orbit.t, orbit.array(["x", "y", "z"]), orbit.array(["vx", "vy", "vz"])
        )
    sc = flight.metadata.get("spacecraft")
    if sc is not None and "toml" in sc:
        flight.spacecraft_toml = sc["toml"]
        flight.spacecraft = parse_spacecraft_toml(
            sc["toml"], "spacecraft.toml (metadata)"
        ).spacecraft
    if src.truncated is not None:
        flight.recovered = total
        flight.warnings.append(
            f"{path}: truncated MCAP file ({src.truncated}); recovered {total} messages "
            "written before the cut"
        )
    return flight
