"""The protobuf codec of flight tables: schemas, the fixed message layout and decoding.

Messages are written with a fixed protobuf layout (every field present, fixed64 wire type),
so a whole batch is serialized by numpy in one go, and read back the same way; messages of
other writers are decoded per message with the schema's FileDescriptorSet. A table message may
start with constant string fields (the microacceleration's point name): the layout is still
fixed per topic. The Foxglove message types (``foxglove.Vector3``, ``foxglove.FrameTransform``,
``foxglove.PoseInFrame``) come from ``foxglove-schemas-protobuf``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor, FileDescriptor
from google.protobuf.message import DecodeError, Message
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.records import Schema

from estimator.astro.constants import R_EARTH
from estimator.astro.timescale import NS
from replay.mcapfile import schema as mcap_schema
from replay.mcapfile.flight import Flight, McapFileError, OrbitSamples, Poses, Transforms
from replay.mcapfile.records import MSG_HEAD, OP_MESSAGE

VECTOR3 = "foxglove.Vector3"
FRAME_TRANSFORM = "foxglove.FrameTransform"
POSE_IN_FRAME = "foxglove.PoseInFrame"
SCENE_UPDATE = "foxglove.SceneUpdate"
TABLE_PACKAGE = "flight_replay"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _descriptor_set(descriptor: Descriptor) -> bytes:
    """The serialized FileDescriptorSet of a message type and every file it depends on."""
    out = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        out.file.append(proto)

    add(descriptor.file)
    return out.SerializeToString()


VECTOR3_SCHEMA = (VECTOR3, _descriptor_set(Vector3.DESCRIPTOR))
FRAME_TRANSFORM_SCHEMA = (FRAME_TRANSFORM, _descriptor_set(FrameTransform.DESCRIPTOR))
POSE_IN_FRAME_SCHEMA = (POSE_IN_FRAME, _descriptor_set(PoseInFrame.DESCRIPTOR))
SCENE_UPDATE_SCHEMA = (SCENE_UPDATE, _descriptor_set(SceneUpdate.DESCRIPTOR))
#: the Earth's radius in the scene (m; a sphere, as in the Rerun view)
EARTH_RADIUS_M = R_EARTH


def encode_earth_scene(t_ns: int, track: np.ndarray, frame: str) -> bytes:
    """A ``foxglove.SceneUpdate`` of one entity ``earth`` in ``frame`` (Greenwich), kept for
    ever: the Earth as a sphere of radius :data:`EARTH_RADIUS_M`, its equator and prime
    meridian just above the surface, and the orbit track ``track`` (N, 3, m) as a line."""
    m = SceneUpdate()
    e = m.entities.add(id="earth", frame_id=frame, frame_locked=True)
    e.timestamp.CopyFrom(_timestamp(t_ns))
    sphere = e.spheres.add()
    sphere.pose.orientation.w = 1.0
    sphere.size.x = sphere.size.y = sphere.size.z = 2 * EARTH_RADIUS_M
    sphere.color.r, sphere.color.g, sphere.color.b, sphere.color.a = 0.16, 0.35, 0.63, 1.0
    a = np.linspace(0.0, 2 * np.pi, 181)
    lift = 1.002 * EARTH_RADIUS_M
    lat = np.linspace(-np.pi / 2, np.pi / 2, 91)
    curves = (
        (np.column_stack([np.cos(a), np.sin(a), 0 * a]) * lift, (0.98, 0.86, 0.31), 3.0),
        (np.column_stack([np.cos(lat), 0 * lat, np.sin(lat)]) * lift, (0.98, 0.47, 0.16), 3.0),
        (np.asarray(track, float), (0.78, 0.78, 0.78), 2.0),
    )
    for points, (r, g, b), thickness in curves:
        line = e.lines.add(type=0, thickness=thickness, scale_invariant=True)  # LINE_STRIP
        line.pose.orientation.w = 1.0
        line.color.r, line.color.g, line.color.b, line.color.a = r, g, b, 1.0
        for x, y, z in points.tolist():
            line.points.add(x=x, y=y, z=z)
    return m.SerializeToString()


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 10**9, nanos=ns % 10**9)


def encode_poses(t_ns: np.ndarray, position: np.ndarray, frame: str) -> list[bytes]:
    """``foxglove.PoseInFrame`` payloads: ``position`` (N, 3) in ``frame``, orientation the
    identity."""
    out = []
    for ns, p in zip(t_ns.tolist(), position.tolist(), strict=True):
        m = PoseInFrame(timestamp=_timestamp(ns), frame_id=frame)
        m.pose.position.x, m.pose.position.y, m.pose.position.z = p
        m.pose.orientation.w = 1.0
        out.append(m.SerializeToString())
    return out


def decode_poses(schema: Schema, raw: RawMessages) -> Poses:
    """A ``foxglove.PoseInFrame`` topic (the frame of its last message)."""
    cls = message_class(schema.name, schema.data)
    payloads = raw.payload_list()
    position = np.empty((len(payloads), 3))
    orientation = np.empty((len(payloads), 4))
    frame = ""
    for k, p in enumerate(payloads):
        m = cls.FromString(p)
        pos, q = m.pose.position, m.pose.orientation
        position[k] = (pos.x, pos.y, pos.z)
        orientation[k] = (q.w, q.x, q.y, q.z)
        frame = m.frame_id
    return Poses(raw.t_ns.view(NS), position, orientation, frame)


def encode_frame_transforms(
    t_ns: np.ndarray, q_wxyz: np.ndarray, translation: np.ndarray, parent: str, child: str
) -> list[bytes]:
    """``foxglove.FrameTransform`` payloads, one per row of ``q_wxyz`` (N, 4) scalar first."""
    out = []
    for ns, a, b in zip(t_ns.tolist(), translation.tolist(), q_wxyz.tolist(), strict=True):
        m = FrameTransform(
            timestamp=_timestamp(ns),
            parent_frame_id=parent,
            child_frame_id=child,
        )
        m.translation.x, m.translation.y, m.translation.z = a
        m.rotation.w, m.rotation.x, m.rotation.y, m.rotation.z = b
        out.append(m.SerializeToString())
    return out


def _message_name(topic: str) -> str:
    parts = [p for p in re.split(r"[^A-Za-z0-9]+", topic) if p]
    name = "".join(p[:1].upper() + p[1:] for p in parts) or "Table"
    return name if name[0].isalpha() else "T" + name


def table_schema(
    topic: str, columns: Sequence[str], name: str | None = None, strings: Sequence[str] = ()
) -> tuple[str, bytes]:
    """(schema name, serialized FileDescriptorSet) of a table topic: the string fields
    ``strings`` first (numbers 1, 2, ...), then one double per column. ``name`` (``package.
    Message``) is the message type; by default one named after the topic."""
    fields = [*strings, *columns]
    for c in fields:
        if not _NAME.match(c):
            raise ValueError(f"table {topic}: column name {c!r} is not a valid identifier")
    if len(set(fields)) != len(fields):
        raise ValueError(f"table {topic}: duplicate column names in {fields}")
    package, msg_name = (name or f"{TABLE_PACKAGE}.{_message_name(topic)}").rsplit(".", 1)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"{package}/{msg_name}.proto", package=package, syntax="proto3"
    )
    msg = fdp.message_type.add(name=msg_name)
    kinds = [descriptor_pb2.FieldDescriptorProto.TYPE_STRING] * len(strings)
    kinds += [descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE] * len(columns)
    for number, (field_name, kind) in enumerate(zip(fields, kinds, strict=True), start=1):
        msg.field.add(
            name=field_name,
            number=number,
            type=kind,
            label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
        )
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp])
    return f"{package}.{msg_name}", fds.SerializeToString()


def string_fields(values: Sequence[str]) -> bytes:
    """The protobuf bytes of string fields 1, 2, ... holding ``values`` (the constant prefix
    of a table message whose schema has ``strings``, :func:`table_schema`)."""
    out = b""
    for number, value in enumerate(values, start=1):
        raw = value.encode()
        out += varint((number << 3) | 2) + varint(len(raw)) + raw
    return out


def varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _fixed_layout(n_fields: int, prefix: int = 0, first: int = 1) -> np.dtype:
    """Packed record dtype: MCAP message header, ``prefix`` constant bytes, then (tag, double)
    for the fields first..first + n_fields − 1."""
    fields = list(MSG_HEAD)
    if prefix:
        fields.append(("prefix", f"V{prefix}"))
    for j in range(first, first + n_fields):
        tag = varint((j << 3) | 1)
        fields += [(f"tag{j}", f"S{len(tag)}"), (f"v{j}", "<f8")]
    return np.dtype(fields)


def fixed_records(
    channel: int,
    t_ns: np.ndarray,
    values: np.ndarray,
    seq0: int,
    prefix: bytes = b"",
    first: int = 1,
) -> tuple[np.ndarray, int]:
    """Serialized message records (a structured array) for rows of ``values`` (N, k): each
    message the bytes ``prefix`` (:func:`string_fields`) then the doubles as fields first..."""
    n, k = values.shape
    dt = _fixed_layout(k, len(prefix), first)
    rec = np.empty(n, dtype=dt)
    rec["op"] = OP_MESSAGE
    rec["length"] = dt.itemsize - 9
    rec["channel"] = channel
    rec["sequence"] = (seq0 + np.arange(n)) & 0xFFFFFFFF
    rec["log_time"] = t_ns
    rec["publish_time"] = t_ns
    if prefix:
        rec["prefix"] = np.frombuffer(prefix, dtype=f"V{len(prefix)}")[0]
    for j in range(first, first + k):
        rec[f"tag{j}"] = varint((j << 3) | 1)
        rec[f"v{j}"] = values[:, j - first]
    return rec, dt.itemsize


def message_class(schema_name: str, data: bytes) -> type[Message]:
    """The message class of a schema record's FileDescriptorSet; ValueError when the
    descriptor is not valid (a damaged or crafted file)."""
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
        pool = descriptor_pool.DescriptorPool()
        for fdp in fds.file:
            pool.Add(fdp)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
    except (TypeError, KeyError, DecodeError) as exc:
        raise ValueError(
            f"schema {schema_name!r} is not a valid protobuf descriptor ({exc})"
        ) from None


def double_fields(schema_name: str, data: bytes) -> list[tuple[int, str]] | None:
    """(number, name) of every double field if the message has only double fields and (say
    a point's name) string fields, else None."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    short = schema_name.rsplit(".", 1)[-1]
    package = schema_name.rsplit(".", 1)[0] if "." in schema_name else ""
    kinds = descriptor_pb2.FieldDescriptorProto
    for fdp in fds.file:
        if fdp.package != package:
            continue
        for m in fdp.message_type:
            if m.name == short:
                if all(f.type in (kinds.TYPE_DOUBLE, kinds.TYPE_STRING) for f in m.field):
                    return sorted(
                        (f.number, f.name) for f in m.field if f.type == kinds.TYPE_DOUBLE
                    )
                return None
    return None


@dataclass
class RawMessages:
    """One channel's messages: log times and payloads (fixed (N, w) uint8 or a list)."""

    t_ns: np.ndarray
    fixed: np.ndarray | None
    payloads: list[bytes] | None

    def __len__(self) -> int:
        return len(self.t_ns)

    def payload_list(self) -> list[bytes]:
        """Every payload as bytes (the fixed-layout rows too)."""
        if self.payloads is not None:
            return self.payloads
        return [] if self.fixed is None else [bytes(r) for r in self.fixed]


def _fixed_view(schema: Schema, raw: RawMessages) -> np.ndarray | None:
    """The fixed-layout payloads of an all-double message type as a structured view (one
    field per double, no copy), None when they are not in this tool's fixed layout."""
    fields = double_fields(schema.name, schema.data) or []
    if raw.fixed is None or not len(raw):
        return None
    expected = b"".join(varint((num << 3) | 1) + b"\0" * 8 for num, _ in fields)
    width = raw.fixed.shape[1]
    if width < len(expected):
        return None
    prefix = width - len(expected)  # constant string fields (if any) before the doubles
    dtype: list = [("prefix", f"V{prefix}")] if prefix else []
    for num, name in fields:
        dtype += [(f"tag{num}", f"S{len(varint((num << 3) | 1))}"), (name, "<f8")]
    rec = raw.fixed.reshape(-1).view(np.dtype(dtype))
    if all((rec[f"tag{num}"] == varint((num << 3) | 1)).all() for num, _ in fields):
        return rec
    return None


def decode_doubles(schema: Schema, raw: RawMessages) -> dict[str, np.ndarray]:
    """Columns of an all-double message type; numpy on the fixed layout, else protobuf."""
    fields = double_fields(schema.name, schema.data) or []
    rec = _fixed_view(schema, raw)
    if rec is not None:
        return {name: rec[name].astype(float) for _, name in fields}
    cls = message_class(schema.name, schema.data)
    payloads = raw.payload_list()
    cols = {name: np.empty(len(raw)) for _, name in fields}
    for k, p in enumerate(payloads):
        msg = cls.FromString(p)
        for _, name in fields:
            cols[name][k] = getattr(msg, name)
    return cols


def decode_vectors(schema: Schema, raw: RawMessages) -> np.ndarray:
    """``foxglove.Vector3`` messages as one (N, 3) array (x, y, z), filled in place from the
    fixed layout (no column copies), else by :func:`decode_doubles`."""
    rec = _fixed_view(schema, raw)
    if rec is None:
        cols = decode_doubles(schema, raw)
        return np.column_stack([cols["x"], cols["y"], cols["z"]])
    xyz = np.empty((len(rec), 3))
    for i, name in enumerate(("x", "y", "z")):
        xyz[:, i] = rec[name]
    return xyz


def decode_transforms(schema: Schema, raw: RawMessages, first_only: bool = False) -> Transforms:
    cls = message_class(schema.name, schema.data)
    payloads = raw.payload_list()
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


def orbit_samples(flight: Flight) -> OrbitSamples | None:
    """The orbit of a read flight: ``/orbit`` poses and ``/orbit/velocity`` vectors at the
    times they share (all of them but in a truncated file, which gets a warning), or (older
    files) the ``/orbit`` table; None without ``/orbit``. An orbit that lacks a part raises
    :class:`McapFileError` naming it."""
    topic = mcap_schema.ORBIT.topic
    poses = flight.poses.get(topic)
    if poses is not None:
        velocity = flight.vectors.get(mcap_schema.ORBIT_VELOCITY)
        both = None
        if velocity is not None:
            t_r, t_v = poses.t.view("int64"), velocity.t.view("int64")
            both = np.intersect1d(t_r, t_v, assume_unique=True, return_indices=True)
        if velocity is None or both is None or not len(both[0]):
            raise McapFileError(
                f"{flight.path}: {mcap_schema.ORBIT_VELOCITY} missing or not at the times of "
                f"{topic} (expected the Earth-relative velocity at every orbit sample)"
            )
        common, i, j = both
        if len(common) < max(len(poses), len(velocity)):  # a truncated file, cut between them
            flight.warnings.append(
                f"{flight.path}: {topic} and {mcap_schema.ORBIT_VELOCITY} differ in their "
                f"times; kept the {len(common):,} orbit samples they share"
            )
        return OrbitSamples(poses.t[i], poses.position[i], velocity.xyz[j])
    table = flight.tables.get(topic)
    if table is None:
        return None
    missing = set(mcap_schema.ORBIT.names) - set(table.columns)
    if missing:
        raise McapFileError(f"{flight.path}: /orbit lacks the fields {', '.join(sorted(missing))}")
    return OrbitSamples(
        table.t, mcap_schema.ORBIT.values(table, "r"), mcap_schema.ORBIT.values(table, "v")
    )
