"""A flight MCAP file loaded into numpy arrays: the data classes the reader returns and the
writer takes, and the error for a file that cannot be read."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimator.spacecraft import Spacecraft


class McapFileError(ValueError):
    """A flight MCAP file that cannot be read (truncated, corrupt, or not a flight file)."""


class TruncatedMcapError(McapFileError):
    """A truncated or corrupt MCAP file whose messages before the cut can be read with
    ``recover=True`` (``replay export --recover``); the message names no option, the command
    that has one adds it."""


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
class Poses:
    """A ``foxglove.PoseInFrame`` topic: ``position`` (N, 3) and ``orientation`` (N, 4, scalar
    first) in the frame ``frame``."""

    t: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    frame: str

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class AttachmentData:
    """An MCAP attachment (the original input files are kept this way). ``data`` is None for
    one checked as it was read but not kept (``read_flight(attachments="verify")``);
    ``sha256`` is the hex digest of its bytes as read from a file ("" for one made here)."""

    name: str
    media_type: str
    log_time_ns: int
    data: bytes | None
    crc_ok: bool = True  # False: the stored CRC does not match the bytes read
    sha256: str = ""

    def content(self) -> bytes:
        """``data``; :class:`McapFileError` naming the attachment when it was not kept."""
        if self.data is None:
            raise McapFileError(f"attachment {self.name!r}: its bytes were checked, not kept")
        return self.data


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
    poses: dict[str, Poses] = field(default_factory=dict)
    attachments: list[AttachmentData] = field(default_factory=list)
    recovered: int | None = None
    warnings: list[str] = field(default_factory=list)
