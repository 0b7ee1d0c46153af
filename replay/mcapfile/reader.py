"""Read a flight MCAP file into numpy arrays (only the chunks of the wanted topics and range).

Files from other writers are read too, through a slower per-message path; a truncated file
keeps the messages before the cut when asked to.
"""

from __future__ import annotations

import hashlib
import io
import os
import stat
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, BinaryIO, Literal

import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import AttachmentIndex, Channel, ChunkIndex, Metadata, MetadataIndex, Schema

from estimator.astro.timescale import NS, parse_iso
from estimator.spacecraft import Spacecraft
from replay.mcapfile import schema as mcap_schema
from replay.mcapfile.codec import (
    FRAME_TRANSFORM,
    POSE_IN_FRAME,
    VECTOR3,
    RawMessages,
    decode_doubles,
    decode_poses,
    decode_transforms,
    decode_vectors,
    double_fields,
    orbit_samples,
)
from replay.mcapfile.flight import (
    AttachmentData,
    Flight,
    McapFileError,
    Table,
    TruncatedMcapError,
    Vectors,
)
from replay.mcapfile.records import (
    HDR,
    MAGIC,
    MSG_HEAD_SIZE,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    chunk_uncompressed_size,
    decompress_chunk,
    parse_records,
    partial_chunk,
    split_messages,
)

_UNINDEXED = "no chunk index in the summary"

#: Largest file read whole (``--recover``, files without chunk indexes), as for raw inputs.
MAX_INPUT_BYTES = 2 * 2**30
#: Most bytes one chunk may decompress to (this tool's chunks are 1 MiB, other writers' a few).
MAX_CHUNK_BYTES = 256 * 2**20
#: Largest plausible payload of one message (bytes) by schema: a Vector3 is 27 bytes, a
#: FrameTransform ~100 plus its two frame names; a table of n doubles 9 n (11 n with long tags).
VECTOR3_BYTES = 256
TRANSFORM_BYTES = 64 * 2**10
#: most bytes of split chunks shared by several channels kept between reads
SHARED_CACHE_BYTES = 256 * 2**20
#: records of a chunk other than messages (schemas and channels written inline)
INLINE_BYTES = 2**20
#: bytes of a channel's split chunks gathered into one block while reading (a few large
#: arrays the OS takes back when freed, instead of thousands the C heap keeps)
MERGE_BYTES = 64 * 2**20
#: bytes of an attachment read (CRC-32, sha256) at a time when it is checked, not kept
ATTACHMENT_PIECE = 8 * 2**20


def memory_budget() -> int:
    """Bytes the decompressed chunks of one read may take: half the memory available
    (``MemAvailable``), 8 GiB where that is not known."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 // 2
    except (OSError, ValueError, IndexError):
        pass
    return 8 * 2**30


def _gib(n: int) -> str:
    return f"{n / 2**30:.3g} GiB" if n >= 2**30 else f"{n / 2**20:.3g} MiB"


def kind_of(schema: Schema, raw: RawMessages) -> tuple[str, tuple[str, ...] | None]:
    """("vectors" | "transforms" | "table" | "other", field names) of a channel's schema;
    any encoding but protobuf is "other" (copied as it is, never decoded)."""
    if schema.encoding != "protobuf":
        return "other", None
    if schema.name == VECTOR3:
        return "vectors", ("x", "y", "z")
    if schema.name == FRAME_TRANSFORM:
        if len(raw):
            msg = decode_transforms(schema, raw, first_only=True)
            return "transforms", (msg.parent, msg.child)
        return "transforms", ("", "")
    fields = _double_fields(schema)
    if fields is not None:
        return "table", tuple(name for _, name in fields)
    return "other", None


class Source:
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
        self._limits: dict[int, int] = {}
        self._shared: dict[int, dict[int, Any]] = {}  # split chunks of several channels
        self._shared_bytes = 0
        self._budget: int | None = None  # memory_budget(), read once
        try:
            self._data = _read_input(path) if recover else None
            with _open_input(path) as f:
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
                raise TruncatedMcapError(f"{path}: truncated or corrupt MCAP file ({problem})")
            self.truncated = problem
            self._scan_file()

    # summary -----------------------------------------------------------------------
    def _read_summary(self, f: BinaryIO) -> str | None:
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
        if summary_start > self._size - 37:
            return "corrupt footer (summary offset beyond the end)"
        f.seek(summary_start)
        summary = f.read(self._size - 37 - summary_start)
        try:
            self._parse_summary(memoryview(summary))
        except (UnicodeDecodeError, struct.error, ValueError, EOFError, IndexError) as exc:
            return f"corrupt summary section ({type(exc).__name__})"
        for ci in self.chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length > summary_start or ci.chunk_length < 9:
                return f"corrupt chunk index (chunk at byte {ci.chunk_start_offset})"
        indexes: list[AttachmentIndex | MetadataIndex] = [*self.attachment_indexes]
        for index in [*indexes, *self.metadata_indexes]:
            if index.offset + index.length > summary_start or index.length < 9:
                return f"corrupt attachment or metadata index (record at byte {index.offset})"
        if self.channels and not self.chunk_indexes:
            return _UNINDEXED
        return None

    def _register(self, op: int, stream: ReadDataStream) -> bool:
        """Keep a schema or channel record; False for any other record."""
        if op == OP_SCHEMA:
            schema = Schema.read(stream)
            self.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = Channel.read(stream)
            self.channels[channel.id] = channel
        else:
            return False
        return True

    def _parse_summary(self, mv: memoryview) -> None:
        for op, start, length in parse_records(mv):
            stream = ReadDataStream(io.BytesIO(mv[start : start + length]))
            if self._register(op, stream):
                continue
            if op == OP_CHUNK_INDEX:
                self.chunk_indexes.append(ChunkIndex.read(stream))
            elif op == OP_ATTACHMENT_INDEX:
                self.attachment_indexes.append(AttachmentIndex.read(stream))
            elif op == OP_METADATA_INDEX:
                self.metadata_indexes.append(MetadataIndex.read(stream))

    # scanning (truncated files) ----------------------------------------------------
    def _scan_file(self) -> None:
        """Walk the records from the start, keeping complete ones and the readable part of a
        chunk that was cut."""
        if self._data is None:
            self._data = _read_input(self.path)
        mv = memoryview(self._data)
        whole = io.BytesIO(self._data)  # the same bytes as a file (no copy), for attachments
        chunks: list[bytes] = []
        loose = bytearray()  # message records outside chunks (unchunked files)
        metadata: dict[str, dict[str, str]] = {}
        attachments: list[AttachmentData] = []
        budget = memory_budget()
        pos = 8
        for op, start, length in parse_records(mv, 8):
            pos = start + length
            body = mv[start : start + length]
            stream = ReadDataStream(io.BytesIO(body))
            if self._register(op, stream):
                continue
            if op == OP_CHUNK:
                where = f"the chunk at byte {start - 9}"
                self._check_chunk(where, chunk_uncompressed_size(body), None, budget)
                budget -= chunk_uncompressed_size(body)
                chunks.append(decompress_chunk(bytes(body), self.path, where))
                self._register_inline(chunks[-1])
            elif op == OP_MESSAGE:
                loose += mv[start - 9 : start + length]
            elif op == OP_METADATA:
                m = Metadata.read(stream)
                metadata[m.name] = dict(m.metadata)
            elif op == OP_ATTACHMENT:
                attachments.append(read_attachment(whole, self.path, start - 9, length + 9, True))
            elif op == OP_DATA_END:
                break
        lost_bytes = len(self._data) - pos
        partial = b""
        if lost_bytes > 9:
            op, _ = HDR.unpack_from(mv, pos)
            if op == OP_CHUNK:
                partial = partial_chunk(bytes(mv[pos + 9 :]))
        if partial:
            self._register_inline(partial)
            # keep only complete message records of the cut chunk
            end = 0
            for _, start, length in parse_records(memoryview(partial)):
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
        for op, start, length in parse_records(mv):
            if op in (OP_SCHEMA, OP_CHANNEL):
                self._register(op, ReadDataStream(io.BytesIO(mv[start : start + length])))

    # messages ----------------------------------------------------------------------
    def topic_ids(self, topics: Iterable[str] | None) -> dict[str, int]:
        ids = {c.topic: cid for cid, c in self.channels.items()}
        if topics is None:
            return ids
        return {t: ids[t] for t in topics if t in ids}

    def channel_messages(
        self, channel_ids: Iterable[int], start: int | None, end: int | None
    ) -> dict[int, RawMessages]:
        """Each wanted channel's messages in [start, end]. A chunk shared by several channels
        is split once for all of them and kept (up to :data:`SHARED_CACHE_BYTES`), so that
        reading its channels one call at a time (copying a file's topics) does not decompress
        and walk it once per channel."""
        wanted = set(channel_ids)
        # each channel's chunks split, gathered into blocks of MERGE_BYTES as they come: a
        # few large arrays, not thousands of chunk-sized ones that the C heap keeps
        blocks: dict[int, list] = {cid: [] for cid in wanted}
        parts: dict[int, list] = {cid: [] for cid in wanted}
        loose = dict.fromkeys(wanted, 0)  # bytes in parts
        if self._scan is not None:
            splits: Iterable[dict[int, Any]] = (
                split_messages(data, wanted) for data in self._scan["chunks"]
            )
        else:
            splits = self._selected_splits(wanted, start, end)
        for split in splits:
            if len(wanted) < len(split):
                found = [c for c in wanted if c in split]
            else:
                found = [c for c in split if c in wanted]
            for cid in found:
                item = split[cid]
                self._check_messages(cid, item)
                parts[cid].append(item)
                loose[cid] += sum(a.nbytes for a in item[0]) + sum(a.nbytes for a in item[1] or ())
                if loose[cid] >= MERGE_BYTES:
                    blocks[cid].append(_concat(parts[cid]))
                    loose[cid] = 0
        return {cid: _merge(blocks.pop(cid) + parts.pop(cid), start, end) for cid in wanted}

    def _selected_splits(
        self, wanted: set[int], start: int | None, end: int | None
    ) -> Iterator[dict[int, Any]]:
        chosen = [
            ci
            for ci in self.chunk_indexes
            if (not ci.message_index_offsets or wanted & ci.message_index_offsets.keys())
            and (start is None or ci.message_end_time >= start)
            and (end is None or ci.message_start_time <= end)
        ]
        chosen.sort(key=lambda ci: ci.chunk_start_offset)
        total = sum(ci.uncompressed_size for ci in chosen)
        if self._budget is None:
            self._budget = memory_budget()
        budget = self._budget
        if total > budget:
            raise McapFileError(
                f"{self.path}: the chunks to read declare {_gib(total)} uncompressed, more than "
                f"the {_gib(budget)} of memory this read may take (half the memory available); "
                "read fewer topics or a shorter time range"
            )
        with _open_input(self.path) as f:
            for ci in chosen:
                offset = ci.chunk_start_offset
                if offset in self._shared:
                    yield self._shared[offset]
                    continue
                where = f"the chunk at byte {offset}"
                f.seek(offset)
                record = f.read(ci.chunk_length)
                if len(record) < ci.chunk_length:
                    raise McapFileError(f"{self.path}: chunk at byte {offset} cut")
                usize = chunk_uncompressed_size(memoryview(record)[9:])
                self._check_chunk(where, usize, self._index_counts(f, ci), budget)
                data = decompress_chunk(record[9:], self.path, where)
                shared = len(ci.message_index_offsets) > 1
                split = split_messages(data, None if shared else wanted)
                if shared and self._shared_bytes + usize <= SHARED_CACHE_BYTES:
                    self._shared[offset] = split
                    self._shared_bytes += usize
                yield split

    def _index_counts(self, f: BinaryIO, ci: ChunkIndex) -> dict[int, int] | None:
        """Messages per channel in a chunk, from its message index records (None if it has
        none or they do not parse)."""
        if not ci.message_index_offsets or not 0 < ci.message_index_length <= 2**31:
            return None
        start = min(ci.message_index_offsets.values())
        f.seek(start)
        mv = memoryview(f.read(ci.message_index_length))
        counts: dict[int, int] = {}
        for op, at, length in parse_records(mv):
            if op != OP_MESSAGE_INDEX or length < 6:
                return None
            cid, size = struct.unpack_from("<HI", mv, at)
            counts[cid] = counts.get(cid, 0) + size // 16
        return counts if set(counts) == set(ci.message_index_offsets) else None

    def _limit(self, cid: int) -> int:
        """Largest plausible payload (bytes) of a message of channel ``cid``
        (:func:`_payload_limit` of its schema; a chunk's worth without one)."""
        if cid not in self._limits:
            channel = self.channels.get(cid)
            schema = self.schemas.get(channel.schema_id) if channel else None
            self._limits[cid] = MAX_CHUNK_BYTES if schema is None else _payload_limit(schema)
        return self._limits[cid]

    def _topics(self, cids: Iterable[int]) -> str:
        names = sorted(self.channels[c].topic if c in self.channels else f"#{c}" for c in cids)
        return ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")

    def _check_chunk(
        self, where: str, usize: int, counts: dict[int, int] | None, budget: int
    ) -> None:
        """Refuse a chunk before decompressing it: more than :data:`MAX_CHUNK_BYTES` or the
        memory ``budget``, or (with its message counts) more than its messages can plausibly
        take by their schemas."""
        limit = min(MAX_CHUNK_BYTES, budget)
        topics = f" ({self._topics(counts)})" if counts and usize > limit else ""
        if usize > limit:
            raise McapFileError(
                f"{self.path}: {where}{topics} declares {usize:,} bytes uncompressed, more than "
                f"the {_gib(limit)} a chunk may take: refused before decompressing "
                "(a damaged or crafted file)"
            )
        if counts:
            plausible = INLINE_BYTES + sum(
                n * (MSG_HEAD_SIZE + self._limit(c)) for c, n in counts.items()
            )
            if usize > plausible:
                n, topics = sum(counts.values()), f" ({self._topics(counts)})"
                raise McapFileError(
                    f"{self.path}: {where}{topics} declares {usize:,} bytes uncompressed for "
                    f"{n:,} message(s), more than their schemas allow ({plausible:,} bytes): "
                    "refused before decompressing (a damaged or crafted file)"
                )

    def _check_messages(self, cid: int, item: tuple) -> None:
        """Refuse a message larger than its schema allows (:meth:`_limit`), naming its topic
        and log time."""
        limit = self._limit(cid)
        times, fixed, payloads = item
        if fixed is not None:
            if fixed[0].shape[1] <= limit:
                return
            t = int(times[0][0])
            size = fixed[0].shape[1]
        else:
            big = next(((k, len(p)) for k, p in enumerate(payloads) if len(p) > limit), None)
            if big is None:
                return
            t, size = int(times[0][big[0]]), big[1]
        schema = self.schemas.get(self.channels[cid].schema_id) if cid in self.channels else None
        name = schema.name if schema else "schema-less"
        when = np.datetime_as_string(np.datetime64(t, "ns"), unit="ms")
        raise McapFileError(
            f"{self.path}: {self._topics([cid])} message at {when}Z is {size:,} bytes, more "
            f"than a {name} message can plausibly be ({limit:,}): refused (a damaged or "
            "crafted file)"
        )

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

    def attachments(self, keep: bool = True) -> list[AttachmentData]:
        """Every attachment, its CRC and sha256 computed as it is read
        (:func:`read_attachment`); ``keep=False`` reads each :data:`ATTACHMENT_PIECE` bytes at
        a time and keeps none of them (``data`` None)."""
        if self._scan is not None:
            found: list[AttachmentData] = self._scan["attachments"]
            return found if keep else [replace(a, data=None) for a in found]
        with _open_input(self.path) as f:
            return [
                read_attachment(f, self.path, ai.offset, ai.length, keep)
                for ai in self.attachment_indexes
            ]


def _payload_limit(schema: Schema) -> int:
    """Largest plausible payload (bytes) of a protobuf message of ``schema``:
    :data:`VECTOR3_BYTES`, :data:`TRANSFORM_BYTES`, 16 per field + 256 for a table of
    doubles; a chunk's worth for any other schema or encoding."""
    if schema.encoding != "protobuf":
        return MAX_CHUNK_BYTES
    if schema.name == VECTOR3:
        return VECTOR3_BYTES
    if schema.name == FRAME_TRANSFORM:
        return TRANSFORM_BYTES
    fields = _double_fields(schema)
    return MAX_CHUNK_BYTES if fields is None else 16 * len(fields) + 256


def _double_fields(schema: Schema) -> list[tuple[int, str]] | None:
    """:func:`double_fields` of a schema, None also when its data is not a protobuf
    descriptor set (a file that labels another encoding as protobuf)."""
    try:
        return double_fields(schema.name, schema.data)
    except (DecodeError, ValueError, TypeError):
        return None


def _open_input(path: Path) -> BinaryIO:
    """``path`` open for reading if it is a regular file; a FIFO, a device or a directory is
    :class:`McapFileError` at once (opened without blocking: a FIFO with no writer would hang)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except IsADirectoryError:
        raise McapFileError(f"{path}: is a directory, expected an MCAP file") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        kind = "a directory" if stat.S_ISDIR(info.st_mode) else "a device or a pipe"
        raise McapFileError(f"{path}: not a regular file ({kind}); expected an MCAP file")
    if hasattr(os, "set_blocking"):
        os.set_blocking(fd, True)
    return open(fd, "rb")


def _read_input(path: Path) -> bytes:
    """The bytes of the regular file ``path``, at most ``MAX_INPUT_BYTES``."""
    with _open_input(path) as f:
        data = f.read(MAX_INPUT_BYTES + 1)
    if len(data) > MAX_INPUT_BYTES:
        raise McapFileError(f"{path}: larger than {MAX_INPUT_BYTES / 2**30:g} GiB: not read")
    return data


def read_attachment(
    f: BinaryIO, path: Path, offset: int, length: int, keep: bool
) -> AttachmentData:
    """The attachment record at byte ``offset`` of ``f`` (``length`` bytes with its opcode and
    length), parsed as it is read: its fields, the CRC-32 of the fields before the stored CRC
    (``crc_ok``: equal, or none stored; MCAP specification) and the sha256 of its data.
    ``keep=False`` reads the data :data:`ATTACHMENT_PIECE` bytes at a time and keeps none of
    it (``data`` None); else it is read once into ``data``."""
    where = f"{path}: attachment record at byte {offset}"
    f.seek(offset)
    head = f.read(HDR.size + 16)
    if len(head) < HDR.size + 16 or HDR.unpack_from(head) != (OP_ATTACHMENT, length - 9):
        raise McapFileError(f"{where}: not an attachment record of its index's length")
    left = length - 9 - 16  # the record's content after log_time, create_time
    crc = zlib.crc32(head[HDR.size :])
    (log_time,) = struct.unpack_from("<Q", head, HDR.size)
    texts = []
    for _ in range(2):  # name, media type: uint32 length + UTF-8
        raw = f.read(4)
        n = struct.unpack("<I", raw)[0] if len(raw) == 4 else left
        if n + 4 > left:
            raise McapFileError(f"{where}: corrupt (a string runs past the record)")
        text = f.read(n)
        if len(text) != n:
            raise McapFileError(f"{where}: cut short (a truncated file)")
        crc = zlib.crc32(raw + text, crc)
        left -= 4 + n
        try:
            texts.append(text.decode())
        except UnicodeDecodeError:
            raise McapFileError(f"{where}: corrupt (a name that is not UTF-8)") from None
    raw = f.read(8)
    size = struct.unpack("<Q", raw)[0] if len(raw) == 8 else left
    if size + 8 + 4 != left:
        raise McapFileError(f"{where}: corrupt (its data length does not fit the record)")
    crc = zlib.crc32(raw, crc)
    sha = hashlib.sha256()
    data: bytes | None = None
    if keep:
        data = f.read(size)
        got = len(data)
        crc = zlib.crc32(data, crc)
        sha.update(data)
    else:
        got = 0
        while got < size:
            piece = f.read(min(ATTACHMENT_PIECE, size - got))
            if not piece:
                break
            crc = zlib.crc32(piece, crc)
            sha.update(piece)
            got += len(piece)
    stored = f.read(4)
    if got != size or len(stored) != 4:
        raise McapFileError(f"{where}: cut short (a truncated file)")
    (stored_crc,) = struct.unpack("<I", stored)
    ok = stored_crc in (0, crc)
    name, media_type = texts
    return AttachmentData(name, media_type, log_time, data, crc_ok=ok, sha256=sha.hexdigest())


def check_attachments(flight: Flight, recover: bool) -> None:
    """Each attachment's CRC, and its sha256 against the provenance (``ROLE.sha256`` for an
    attachment ``ROLE/NAME``, written by ``replay convert``): a mismatch raises
    :class:`McapFileError` naming the attachment; with ``recover`` it is left out of
    ``flight.attachments`` with a warning."""
    provenance = flight.metadata.get(mcap_schema.PROVENANCE_METADATA, {})
    kept = []
    for a in flight.attachments:
        digest = provenance.get(f"{a.name.split('/', 1)[0]}.sha256") if "/" in a.name else None
        problem = None
        if not a.crc_ok:
            problem = "CRC mismatch (its bytes are corrupt)"
        elif digest and a.sha256 != digest:
            problem = "sha256 differs from the one recorded at conversion (its bytes changed)"
        if problem is None:
            kept.append(a)
        elif recover:
            flight.warnings.append(f"{flight.path}: attachment {a.name!r}: {problem}; left out")
        else:
            raise McapFileError(
                f"{flight.path}: attachment {a.name!r}: {problem}; "
                "`replay export --recover` exports the rest"
            )
    flight.attachments = kept


def _concat(items: list) -> tuple:
    """The parts ``items`` of one channel (``split_messages``, in order) as one part; each
    is copied once and dropped from ``items`` (emptied), so the parts and the whole are not
    held twice."""
    n = sum(len(t) for item in items for t in item[0])
    widths = {item[1][0].shape[1] for item in items if item[1] is not None}
    uniform = all(item[1] is not None for item in items) and len(widths) == 1
    times = np.empty(n, np.int64)
    fixed = np.empty((n, widths.pop()), np.uint8) if uniform else None
    payloads: list[bytes] | None = None if uniform else []
    pos = 0
    items.reverse()
    while items:
        part_times, part_fixed, part_payloads = items.pop()
        for k, t in enumerate(part_times):
            times[pos : pos + len(t)] = t
            if fixed is not None:
                fixed[pos : pos + len(t)] = part_fixed[k]
            pos += len(t)
        if payloads is not None:
            if part_fixed is not None:
                payloads += [bytes(row) for block in part_fixed for row in block]
            else:
                payloads += part_payloads
    return [times], None if fixed is None else [fixed], payloads


def _merge(items: list, start: int | None, end: int | None) -> RawMessages:
    """One channel's messages from its parts (:func:`_concat`, ``items`` emptied), in time
    order and within [start, end]."""
    if not items:
        return RawMessages(np.empty(0, np.int64), np.empty((0, 0), np.uint8), None)
    (times,), fixed_list, payloads = _concat(items)
    fixed = None if fixed_list is None else fixed_list[0]
    if np.any(times[1:] < times[:-1]):  # chunks out of order (another writer)
        order = np.argsort(times, kind="stable")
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
    return RawMessages(times, fixed, payloads)


#: a time range bound: ``datetime64``, an ISO-8601 string or None (open)
TimeBound = np.datetime64 | str | None


def _time_ns(t: TimeBound) -> int | None:
    if t is None:
        return None
    if isinstance(t, str):
        return int(parse_iso(t).astype("int64"))
    return int(np.asarray(t, NS).astype("int64"))


#: What reading a damaged file can raise below the MCAP library and the decoders.
_DAMAGE = (
    ValueError,
    struct.error,
    EOFError,
    IndexError,
    KeyError,
    OverflowError,
    McapError,
    zstandard.ZstdError,
    DecodeError,
)


def read_flight(
    path: str | os.PathLike,
    topics: Iterable[str] | None = None,
    start: TimeBound = None,
    end: TimeBound = None,
    recover: bool = False,
    parse_spacecraft: Callable[[str, str], Spacecraft] | None = None,
    attachments: bool | Literal["verify"] = True,
) -> Flight:
    """Load a flight MCAP file into numpy arrays.

    ``topics`` limits the topics read (``None``: all); ``start``/``end`` (``datetime64`` or
    ISO strings, inclusive) limit the time range. Only the chunks that hold the wanted topics
    and overlap the range are read and decompressed. A truncated file raises
    :class:`McapFileError` naming it, unless ``recover``: then the messages before the cut
    are kept, ``Flight.recovered`` holds their number and ``Flight.warnings`` says so.
    ``parse_spacecraft(text, source)`` turns the ``spacecraft.toml`` text kept in the metadata
    into ``Flight.spacecraft`` (``replay.formats.spacecraft_toml.spacecraft_from_toml``).
    Each attachment's CRC and sha256 (against the provenance) are checked as it is read
    (:func:`check_attachments`); ``attachments="verify"`` checks them a few MiB at a time
    and keeps no bytes (``data`` None: an original input file of a GiB costs no memory);
    ``attachments=False`` leaves the attachments (the original input files) unread: a slice
    of a long archive then costs only its chunks.
    """
    path = Path(path)
    start_ns, end_ns = _time_ns(start), _time_ns(end)
    try:
        src = Source(path, recover=recover)
        ids = src.topic_ids(topics)
        raws = src.channel_messages(ids.values(), start_ns, end_ns)
        files = src.attachments(keep=attachments is True) if attachments else []
        flight = Flight(path=path, metadata=src.metadata(), attachments=files)
        check_attachments(flight, recover)
        total = 0
        for topic, cid in ids.items():
            total += len(raws[cid])
            _decode(flight, src, topic, cid, raws.pop(cid))  # its payloads freed once decoded
        _check_finite(flight)
        flight.mag = flight.vectors.get(mcap_schema.MAG)
        flight.gyro = flight.vectors.get(mcap_schema.GYRO)
        flight.orbit = orbit_samples(flight)
    except McapFileError:
        raise
    except _DAMAGE as exc:  # a damaged record the MCAP library or a decoder choked on
        raise McapFileError(
            f"{path}: damaged MCAP file ({type(exc).__name__}: {str(exc)[:200]})"
        ) from None
    sc = flight.metadata.get(mcap_schema.SPACECRAFT_METADATA)
    if sc is not None and "toml" in sc:
        flight.spacecraft_toml = sc["toml"]
        if parse_spacecraft is not None:
            flight.spacecraft = parse_spacecraft(sc["toml"], f"{path}: spacecraft.toml (metadata)")
    if src.truncated is not None:
        flight.recovered = total
        flight.warnings.append(
            f"{path}: truncated MCAP file ({src.truncated}); recovered {total} messages "
            "written before the cut"
        )
    return flight


def _decode(flight: Flight, src: Source, topic: str, cid: int, raw: RawMessages) -> None:
    """Decode the messages ``raw`` of channel ``cid`` into ``flight`` by their schema:
    vectors, transforms, poses or a table; another writer's other encodings are left out."""
    schema = src.schemas.get(src.channels[cid].schema_id)
    if schema is None:
        return
    encoding = src.channels[cid].message_encoding
    if schema.encoding != "protobuf" or encoding != "protobuf":
        if topic in (mcap_schema.MAG, mcap_schema.GYRO, mcap_schema.ORBIT.topic):
            raise McapFileError(
                f"{flight.path}: {topic} is encoded as {encoding!r} (schema {schema.name!r}, "
                f"{schema.encoding!r}); this tool reads {topic} as protobuf, as "
                "`replay convert` writes it"
            )
        return  # another writer's topic in another encoding: not read
    t = raw.t_ns.view(NS)
    if schema.name == VECTOR3:
        flight.vectors[topic] = Vectors(t, decode_vectors(schema, raw))
    elif schema.name == FRAME_TRANSFORM:
        flight.transforms[topic] = decode_transforms(schema, raw)
    elif schema.name == POSE_IN_FRAME:
        flight.poses[topic] = decode_poses(schema, raw)
    elif _double_fields(schema) is not None:
        flight.tables[topic] = Table(t, decode_doubles(schema, raw))


def _check_finite(flight: Flight) -> None:
    """No topic may hold NaN or infinity (the tool never writes them: such a file is crafted
    or the output of a diverged run, and its values must not reach a CSV or a .rrd)."""
    arrays = {topic: list(table.columns.values()) for topic, table in flight.tables.items()}
    arrays |= {topic: [v.xyz] for topic, v in flight.vectors.items()}
    arrays |= {topic: [tr.q_wxyz, tr.translation] for topic, tr in flight.transforms.items()}
    arrays |= {topic: [p.position, p.orientation] for topic, p in flight.poses.items()}
    for topic, values in arrays.items():
        bad = sum(int(np.count_nonzero(~np.isfinite(v))) for v in values)
        if bad:
            raise McapFileError(
                f"{flight.path}: {topic} holds {bad:,} non-finite values (NaN or infinity); "
                "refused (the output of a diverged estimate, or a damaged file)"
            )
