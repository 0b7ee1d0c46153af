"""Write a flight MCAP file: vectorized, zstd chunks, published atomically (replay.atomic).

Layout (docs/ARCHITECTURE.md, "MCAP layout"; docs/foxglove.md): every message is one sample,
its MCAP log time is the sample time (ns since the UNIX epoch, UTC). Four kinds of topics:

* *vectors* — ``foxglove.Vector3`` (``/mag`` nT sensor frame, ``/gyro`` rad/s body frame,
  ``/orbit/velocity`` m/s Greenwich);
* *poses* — ``foxglove.PoseInFrame`` (``/orbit``: the position in the Greenwich frame);
* *tables* — a message type with named ``double`` fields built per topic with
  ``descriptor_pb2`` (every ``/estimate/*`` table; the microacceleration topics share one
  type that also holds the point's name); Foxglove and Rerun decode it from the
  FileDescriptorSet stored in the schema;
* *transforms* — ``foxglove.FrameTransform`` (``/estimate/attitude``: Greenwich → body, the
  attitude and the position);
* *scene* — ``foxglove.SceneUpdate`` (``/scene/earth``: the Earth and the orbit track for
  Foxglove's 3D panel).

The records themselves are standard MCAP (chunk per channel with message indexes, a full
summary with chunk, attachment and metadata indexes and statistics); any MCAP reader opens
the file.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import struct
import sys
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
import numpy.typing as npt
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import (
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from estimator.astro.timescale import NS
from replay import __version__
from replay.atomic import OutputExistsError, atomic_file
from replay.mcapfile import schema as mcap_schema
from replay.mcapfile.codec import (
    FRAME_TRANSFORM_SCHEMA,
    POSE_IN_FRAME_SCHEMA,
    SCENE_UPDATE_SCHEMA,
    VECTOR3_SCHEMA,
    encode_earth_scene,
    encode_frame_transforms,
    encode_poses,
    fixed_records,
    string_fields,
    table_schema,
)
from replay.mcapfile.flight import AttachmentData, McapFileError, OrbitSamples, Table, Vectors
from replay.mcapfile.reader import Source, kind_of
from replay.mcapfile.records import (
    HDR,
    MAGIC,
    MSG_HEAD,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
)

LIBRARY = f"flight-replay/{__version__}"
CHUNK_BYTES = 1 << 20  # uncompressed chunk target size
COPY_MESSAGES = 1 << 20  # messages of one channel turned into records at a time by copy_from
COPY_BYTES = 16 << 20  # bytes of an attachment read and written at a time by copy_from
ZSTD_LEVEL = 3


def _as_ns(t: npt.ArrayLike) -> np.ndarray:
    t = np.asarray(t)
    if np.issubdtype(t.dtype, np.datetime64):
        return t.astype(NS).view("int64")
    return t.astype("int64")


class _ChannelState:
    def __init__(
        self,
        cid: int,
        topic: str,
        kind: str,
        layout: tuple[str, ...] | None,
        encoding: tuple[str, str | None],
    ) -> None:
        self.id = cid
        self.topic = topic
        self.kind = kind
        self.layout = layout
        self.encoding = encoding  # (message encoding, schema encoding or None: schema-less)
        self.pending: list[np.ndarray] = []  # raw record bytes as uint8 arrays
        self.pending_times: list[np.ndarray] = []
        self.pending_sizes: list[np.ndarray] = []
        self.pending_bytes = 0
        self.count = 0
        self.last_t: int | None = None


class FlightWriter:
    """Write a flight MCAP file through :func:`replay.atomic.atomic_file`: an exclusive
    temporary in the same directory, re-opened with the official MCAP reader and its summary
    checked against what was written, then published (no-clobber unless ``force``).

    Use as a context manager; an exception (or a signal) inside the block deletes the
    temporary and leaves any previous ``path`` as it was. ``path`` must not exist unless
    ``force`` (:class:`replay.atomic.OutputExistsError`); missing parent directories are
    created. Times are ``datetime64[ns]`` (or
    int64 ns since the UNIX epoch) and must not decrease within a topic.
    """

    def __init__(self, path: str | os.PathLike, force: bool = False) -> None:
        self.path = Path(path)
        self.force = force
        if os.path.lexists(self.path) and not force:
            raise OutputExistsError(f"{self.path} exists (use --force to overwrite)")
        self._output = contextlib.ExitStack()
        self._size = 0  # bytes written when the file is complete
        self._f: IO[bytes] | None = None
        self._schemas: dict[tuple[str, bytes, str], Schema] = {}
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
        out = self._output.enter_context(
            atomic_file(self.path, force=self.force, verify=self._verify)
        )
        try:
            self._f = out.file
            self._f.write(MAGIC)
            self._write_record(Header(profile="", library=LIBRARY))
        except BaseException:
            self._output.__exit__(*sys.exc_info())
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool:
        if exc_type is None:
            try:
                self._finish()
            except BaseException as error:
                self._output.__exit__(type(error), error, error.__traceback__)
                raise
        return bool(self._output.__exit__(exc_type, exc, tb))

    def _verify(self, temp: Path) -> None:
        """The written file re-opened with the official reader: its summary must list the
        messages, chunks and attachments written, and the file end where the writer ended."""
        assert self._f is not None
        try:
            with open(temp, "rb") as f:
                summary = make_reader(f).get_summary()
        except Exception as exc:  # the official reader's errors on a broken file vary
            raise McapFileError(f"{temp}: cannot be read back ({exc})") from exc
        if summary is None or summary.statistics is None:
            raise McapFileError(f"{temp}: no summary section")
        stats = summary.statistics
        found = (stats.message_count, len(summary.chunk_indexes), stats.attachment_count)
        wrote = (self._message_count, len(self._chunk_indexes), len(self._attachment_indexes))
        if found != wrote or temp.stat().st_size != self._size:
            raise McapFileError(
                f"{temp}: summary lists (messages, chunks, attachments) {found}, "
                f"{temp.stat().st_size} bytes; written {wrote}, {self._size} bytes"
            )

    # records -----------------------------------------------------------------------
    def _write_record(self, record: McapRecord) -> tuple[int, int]:
        assert self._f is not None, "use FlightWriter as a context manager"
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        offset = self._f.tell()
        self._f.write(data)
        return offset, len(data)

    def _schema_id(self, name: str, data: bytes, encoding: str = "protobuf") -> int:
        key = (name, data, encoding)
        if key not in self._schemas:
            schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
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
        encoding: tuple[str, str | None] = ("protobuf", "protobuf"),
    ) -> _ChannelState:
        """The channel of ``topic``, its Channel (and Schema) record written on first use;
        ``encoding`` is (message encoding, schema encoding or None for a schema-less channel,
        schema id 0)."""
        ch = self._channels.get(topic)
        if ch is not None:
            if ch.kind != kind or ch.layout != layout or ch.encoding != encoding:
                raise ValueError(f"topic {topic} already written with another message type")
            return ch
        message_encoding, schema_encoding = encoding
        sid = (
            0
            if schema_encoding is None
            else self._schema_id(schema_name, schema_data, schema_encoding)
        )
        ch = _ChannelState(len(self._channels) + 1, topic, kind, layout, encoding)
        record = Channel(
            id=ch.id,
            topic=topic,
            message_encoding=message_encoding,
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
        self._f.write(HDR.pack(OP_CHUNK, len(head) + len(compressed)))
        self._f.write(head)
        self._f.write(compressed)
        chunk_length = self._f.tell() - chunk_offset
        index = np.empty(len(times), dtype=[("t", "<u8"), ("o", "<u8")])
        index["t"] = times
        index["o"] = offsets
        body = struct.pack("<HI", ch.id, index.nbytes) + index.tobytes()
        mi_offset = self._f.tell()
        self._f.write(HDR.pack(OP_MESSAGE_INDEX, len(body)))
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
        t: npt.ArrayLike,
        values: npt.ArrayLike,
        strings: tuple[str, ...] = (),
    ) -> None:
        """Fixed-layout messages: the constant string fields ``strings`` (numbers 1, 2, ...),
        then one double per name of ``layout``."""
        t_ns = _as_ns(t)
        values = np.asarray(values, dtype="<f8").reshape(len(t_ns), len(layout))
        ch = self._channel(topic, kind, schema[0], schema[1], layout)
        self._check_times(ch, t_ns)
        if len(t_ns) == 0:
            return
        prefix = string_fields(strings)
        rec, size = fixed_records(ch.id, t_ns, values, ch.count, prefix, 1 + len(strings))
        self._append(ch, t_ns, rec.view("u1"), np.full(len(t_ns), size, dtype=np.int64))

    # public API --------------------------------------------------------------------
    def add_vectors(self, topic: str, t: npt.ArrayLike, xyz: npt.ArrayLike) -> None:
        """``foxglove.Vector3`` messages (one per row of ``xyz`` (N, 3)) at times ``t``."""
        self._add_fixed(topic, "vectors", VECTOR3_SCHEMA, ("x", "y", "z"), t, xyz)

    def add_table(self, topic: str, t: npt.ArrayLike, columns: dict[str, np.ndarray]) -> None:
        """A table topic: one message per time, one double field per column (order kept). A
        microacceleration topic (``/estimate/microaccel/<point>``) has the message type
        :data:`~replay.mcapfile.schema.MICROACCEL_SCHEMA` of every point, the point's name in
        its first field."""
        names = tuple(columns)
        values = np.column_stack([np.asarray(columns[c], dtype=float) for c in names])
        point = mcap_schema.microaccel_point(topic)
        if point is None:
            self._add_fixed(topic, "table", table_schema(topic, names), names, t, values)
            return
        strings = (mcap_schema.MICROACCEL_POINT_FIELD,)
        schema = table_schema(topic, names, mcap_schema.MICROACCEL_SCHEMA, strings)
        self._add_fixed(topic, "table", schema, names, t, values, (point,))

    def add_orbit(self, orbit: OrbitSamples) -> None:
        """``/orbit`` (``foxglove.PoseInFrame``: r in the Greenwich frame, orientation the
        identity) and ``/orbit/velocity`` (``foxglove.Vector3``: v) at the orbit's times."""
        t_ns = _as_ns(orbit.t)
        r = np.asarray(orbit.r, dtype=float).reshape(len(t_ns), 3)
        name, data = POSE_IN_FRAME_SCHEMA
        ch = self._channel(mcap_schema.ORBIT.topic, "poses", name, data, (mcap_schema.GREENWICH,))
        self._check_times(ch, t_ns)
        if len(t_ns):
            self._add_payloads(ch, t_ns, encode_poses(t_ns, r, mcap_schema.GREENWICH))
        self.add_vectors(mcap_schema.ORBIT_VELOCITY, orbit.t, orbit.v)

    def add_frame_transforms(
        self,
        topic: str,
        t: npt.ArrayLike,
        q_wxyz: npt.ArrayLike,
        parent: str,
        child: str,
        translation: npt.ArrayLike | None = None,
    ) -> None:
        """``foxglove.FrameTransform`` messages (rotation ``q_wxyz`` (N, 4) scalar first)."""
        t_ns = _as_ns(t)
        q = np.asarray(q_wxyz, dtype=float).reshape(len(t_ns), 4)
        tr = np.zeros((len(t_ns), 3)) if translation is None else np.asarray(translation, float)
        tr = tr.reshape(len(t_ns), 3)
        name, data = FRAME_TRANSFORM_SCHEMA
        ch = self._channel(topic, "transforms", name, data, (parent, child))
        self._check_times(ch, t_ns)
        if len(t_ns) == 0:
            return
        self._add_payloads(ch, t_ns, encode_frame_transforms(t_ns, q, tr, parent, child))

    def add_earth_scene(self, t: npt.ArrayLike, track: npt.ArrayLike) -> None:
        """:data:`~replay.mcapfile.schema.SCENE` (``foxglove.SceneUpdate``): the Earth, its
        equator and prime meridian and the orbit track ``track`` (N, 3, m, Greenwich), one
        message at the time ``t``."""
        t_ns = _as_ns(np.asarray([t]).ravel()[:1])
        name, data = SCENE_UPDATE_SCHEMA
        ch = self._channel(mcap_schema.SCENE, "scene", name, data, (mcap_schema.GREENWICH,))
        self._check_times(ch, t_ns)
        payload = encode_earth_scene(int(t_ns[0]), np.asarray(track, float), mcap_schema.GREENWICH)
        self._add_payloads(ch, t_ns, [payload])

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
        self,
        name: str,
        data: bytes,
        media_type: str = "application/octet-stream",
        log_time_ns: int = 0,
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
        self._f.write(HDR.pack(OP_ATTACHMENT, len(head) + len(data) + 4) + head)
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
        src = Source(Path(path))
        for cid, channel in src.channels.items():
            if channel.topic in excluded:
                continue
            schema = src.schemas.get(channel.schema_id)
            if schema is None and channel.schema_id != 0:
                raise McapFileError(
                    f"{path}: channel {channel.topic} names schema {channel.schema_id}, which "
                    "the file does not hold"
                )
            raw = src.channel_messages([cid], None, None)[cid]
            kind, layout = (
                kind_of(schema, raw)
                if schema is not None and channel.message_encoding == "protobuf"
                else ("other", None)
            )
            ch = self._channel(
                channel.topic,
                kind,
                schema.name if schema else "",
                schema.data if schema else b"",
                layout,
                dict(channel.metadata),
                (channel.message_encoding, schema.encoding if schema else None),
            )
            if len(raw.t_ns) == 0:
                continue
            self._check_times(ch, raw.t_ns)
            if raw.fixed is not None:
                width = raw.fixed.shape[1]
                payloads = raw.fixed.view(f"V{width}").ravel()
                for first in range(0, len(raw.t_ns), COPY_MESSAGES):  # a slice at a time
                    t_ns = raw.t_ns[first : first + COPY_MESSAGES]
                    rec = np.empty(len(t_ns), dtype=MSG_HEAD + [("data", f"V{width}")])
                    rec["op"] = OP_MESSAGE
                    rec["length"] = 22 + width
                    rec["channel"] = ch.id
                    rec["sequence"] = (ch.count + np.arange(len(t_ns))) & 0xFFFFFFFF
                    rec["log_time"] = t_ns
                    rec["publish_time"] = t_ns
                    rec["data"] = payloads[first : first + COPY_MESSAGES]
                    sizes = np.full(len(t_ns), rec.dtype.itemsize, dtype=np.int64)
                    self._append(ch, t_ns, rec.view("u1"), sizes)
            else:
                self._add_payloads(ch, raw.t_ns, raw.payload_list())
            del raw
        if metadata:
            for name, data in src.metadata().items():
                if name not in excluded:
                    self.add_metadata(name, data)
        if attachments and src.attachment_indexes:
            self._copy_attachment_records(src)
        elif attachments:  # a file without a summary: the attachments its scan found
            for a in src.attachments():
                self.add_attachment(a.name, a.content(), a.media_type, a.log_time_ns)

    def _copy_attachment_records(self, src: Source) -> None:
        """The attachment records of ``src`` byte for byte (their CRCs included), read and
        written :data:`COPY_BYTES` at a time: an original input file of a GiB is never held
        in memory whole."""
        assert self._f is not None
        with open(src.path, "rb") as f:
            for ai in src.attachment_indexes:
                f.seek(ai.offset)
                head = f.read(HDR.size)
                if len(head) < HDR.size or HDR.unpack(head) != (
                    OP_ATTACHMENT,
                    ai.length - HDR.size,
                ):
                    raise McapFileError(
                        f"{src.path}: attachment {ai.name!r}: its index does not point at an "
                        f"attachment record (byte {ai.offset})"
                    )
                offset = self._f.tell()
                self._f.write(head)
                left = ai.length - HDR.size
                while left:
                    piece = f.read(min(left, COPY_BYTES))
                    if not piece:
                        raise McapFileError(
                            f"{src.path}: attachment {ai.name!r} is cut short (truncated file)"
                        )
                    self._f.write(piece)
                    left -= len(piece)
                self._attachment_indexes.append(replace(ai, offset=offset))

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
        self._size = self._f.tell()


def write_flight(
    path: str | os.PathLike,
    *,
    mag: Vectors,
    orbit: OrbitSamples,
    gyro: Vectors | None = None,
    metadata: dict[str, dict[str, str]] | None = None,
    attachments: Sequence[AttachmentData] = (),
    force: bool = False,
    tables: dict[str, Table] | None = None,
) -> Path:
    """Write an ingest flight file (``/mag``, ``/gyro``, ``/orbit`` and ``/orbit/velocity``,
    further ``tables`` such as ``/reference/attitude``, metadata, attachments)."""
    with FlightWriter(path, force=force) as w:
        w.add_vectors(mcap_schema.MAG, mag.t, mag.xyz)
        if gyro is not None:
            w.add_vectors(mcap_schema.GYRO, gyro.t, gyro.xyz)
        w.add_orbit(orbit)
        for topic, table in (tables or {}).items():
            w.add_table(topic, table.t, table.columns)
        for name, data in (metadata or {}).items():
            w.add_metadata(name, data)
        for a in attachments:
            w.add_attachment(a.name, a.content(), a.media_type, a.log_time_ns)
    return Path(path)


def orbit_columns(orbit: OrbitSamples) -> dict[str, np.ndarray]:
    """The orbit as table columns (:data:`~replay.mcapfile.schema.ORBIT`), Greenwich: the
    layout of ``/orbit`` in older files, which the reader still reads."""
    return mcap_schema.ORBIT.columns({"r": orbit.r, "v": orbit.v})
