"""ROS bags (ROS 1 ``.bag``; ROS 2 sqlite3 or MCAP) → one recorded route in the sequence-file format.

Bags are read with rosbags' ``AnyReader`` (pure Python: no ROS install). The
bag's own message definitions are used; a bag without any (an old ROS 2
sqlite3 bag) is read with rosbags' latest ROS 2 typestore, and the import
says so.

**Rows.** One row per message of the bits topic (``std_msgs/UInt8MultiArray``,
also ``Int8``/``Int32``/``UInt32MultiArray``, holding [front, right, back,
left]), or per image set: the front view's messages drive the rows and each
other view is its message nearest in time, within ``image_sync_s``
(``sensor_msgs/CompressedImage`` holding JPEG or PNG, or a raw
``sensor_msgs/Image``).

**Stamps.** A message with a header is stamped by ``header.stamp``; one
without (the bits arrays, ``std_msgs/Float64``) by the time the bag recorded
it. ``stamps="bag"`` uses the recording times for every stream (for a robot
whose header clocks disagree). A zero header stamp (never set) is refused.

**Interpolation.** Every other stream is interpolated at each row's stamp,
linearly between the two messages around it; streams run at any rate and
need not share stamps:

* ``sensor_msgs/NavSatFix`` → ``lat``, ``lon`` (the truth); fixes with
  status −1 (no fix) or a non-finite position are skipped;
* ``sensor_msgs/Imu`` orientation → ``heading_deg``: the quaternion is ENU
  (x east, y north, z up) and the body's x axis points forward (REP-103), so
  the yaw ψ (counter-clockwise from east) is the compass heading of travel
  90° − ψ; messages whose orientation is unknown (``orientation_covariance[0]
  = −1``, or a zero quaternion) are skipped. Or ``std_msgs/Float64`` holding
  compass degrees. Headings are interpolated the short way round (359° and
  1° meet at 0°, not 180°);
* ``nav_msgs/Odometry`` → ``distance_m``: the path length of the odometry
  positions (x, y in the odometry frame) travelled between consecutive rows,
  not the straight line between them (the cumulative path length is
  interpolated at the row stamps).

Rows outside the time span of any interpolated stream cannot be interpolated
and are dropped (counted); no row inside every span is an error.

How it fails (a :class:`~maps.errors.DataError`, one line): a bag that does
not open or a message that does not decode (a corrupt bag), a topic the bag
does not have (the error lists the bag's topics and types), a topic of the
wrong message type, a bits message that is not four 0/1 values, a compressed
image that is neither JPEG nor PNG, a raw image encoding other than
``rgb8``/``bgr8``/``rgba8``/``bgra8``/``mono8``/``mono16``, a stream with no
usable message, no overlap in time.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.dense.sequence_files import RecordedSequence
from maps.errors import DataError
from maps.geodesy import on_globe

VIEWS: tuple[str, ...] = ("front", "right", "back", "left")  # the project's bit and view order
BITS_TYPES: tuple[str, ...] = ("std_msgs/msg/UInt8MultiArray", "std_msgs/msg/Int8MultiArray",
                               "std_msgs/msg/Int32MultiArray", "std_msgs/msg/UInt32MultiArray")
IMAGE_TYPES: tuple[str, ...] = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
ACCEPTED_TYPES: dict[str, tuple[str, ...]] = {
    "bits": BITS_TYPES, "images": IMAGE_TYPES, "fix": ("sensor_msgs/msg/NavSatFix",),
    "odom": ("nav_msgs/msg/Odometry",), "imu": ("sensor_msgs/msg/Imu",), "heading": ("std_msgs/msg/Float64",)}
FLAGS: dict[str, str] = {"bits": "--bits-topic", "images": "--image-topics", "fix": "--fix-topic",
                         "odom": "--odom-topic", "imu": "--imu-topic", "heading": "--heading-topic"}
RAW_ENCODINGS: tuple[str, ...] = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16")
STAMPS: tuple[str, ...] = ("header", "bag")
IMAGE_SYNC_S = 0.05  # default: the other views' images lie within 50 ms of the front one's
NO_FIX = -1  # sensor_msgs/NavSatStatus.STATUS_NO_FIX


@dataclass(frozen=True)
class BagTopics:
    """Which topic holds what (None: not recorded). ``images``: the four view topics, front, right, back, left."""

    bits: str | None = None
    images: tuple[str, str, str, str] | None = None
    fix: str | None = None
    odom: str | None = None
    imu: str | None = None
    heading: str | None = None

    def check(self) -> None:
        """Refuse a choice no sequence can come from (DataError naming the flags)."""
        if (self.bits is None) == (self.images is None):
            raise DataError("--bits-topic / --image-topics: give exactly one (the rows: one per bits message or "
                            "per image set)")
        if self.images is not None and len(self.images) != 4:
            raise DataError(f"--image-topics: expected 4 topics (front, right, back, left), got {len(self.images)}")
        if self.imu is not None and self.heading is not None:
            raise DataError("--imu-topic / --heading-topic: give at most one source of the heading")
        seen: set[str] = set()
        for _, topic in self.topics():
            if topic in seen:
                raise DataError(f"topic {topic}: named for two streams; each stream has its own topic")
            seen.add(topic)

    def topics(self) -> list[tuple[str, str]]:
        """(role, topic) of every topic named; the four image topics as roles ``images:front`` …."""
        out: list[tuple[str, str]] = []
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if f.name == "images":
                out += [(f"images:{v}", t) for v, t in zip(VIEWS, value)]
            else:
                out.append((f.name, value))
        return out


def _flag(role: str) -> str:
    return FLAGS[role.partition(":")[0]]


@dataclass
class Stream:
    """One interpolated stream: sorted stamps (ns) and one row of values per stamp."""

    topic: str
    stamps_ns: np.ndarray
    values: np.ndarray
    n_messages: int
    skipped: int = 0


@dataclass
class BagRecording:
    """What :func:`read_bag` found: the rows, the streams and what was skipped.

    Attributes
    ----------
    path
        The bag.
    rows_ns
        (R,) int64 stamp of each row, sorted.
    bits
        (R, 4) uint8 bits, or None (image rows).
    row_images
        (R, 4) int64: per row and view, the index of its message among that view topic's messages (image rows).
    streams
        ``fix`` (lat, lon), ``imu`` / ``heading`` (compass degrees), ``odom`` (x, y metres).
    notes
        What was done that a user should know (printed by the command).
    """

    path: Path
    topics: BagTopics
    rows_ns: np.ndarray
    bits: np.ndarray | None
    row_images: np.ndarray | None
    streams: dict[str, Stream]
    stamps: str
    notes: list[str] = field(default_factory=list)


# --------------------------------------------------------------------- numbers
def _sorted_unique(stamps_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted by stamp; of messages sharing a stamp, the last recorded is kept (interpolation needs distinct x)."""
    order = np.argsort(stamps_ns, kind="stable")
    t, v = stamps_ns[order], values[order]
    last = np.r_[t[1:] != t[:-1], True]
    return t[last], v[last]


def interpolate(at_ns: np.ndarray, stamps_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of (M,) or (M, C) ``values`` stamped ``stamps_ns`` (sorted, distinct) at ``at_ns``.

    Stamps are taken relative to the first sample before the conversion to
    float, so nanosecond stamps of any epoch keep their resolution.
    """
    origin = stamps_ns[0]
    x = (np.asarray(at_ns, dtype=np.int64) - origin).astype(np.float64)
    xp = (np.asarray(stamps_ns, dtype=np.int64) - origin).astype(np.float64)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        return np.interp(x, xp, v)
    return np.column_stack([np.interp(x, xp, v[:, c]) for c in range(v.shape[1])])


def interpolate_heading_deg(at_ns: np.ndarray, stamps_ns: np.ndarray, heading_deg: np.ndarray) -> np.ndarray:
    """Compass headings interpolated the short way round (unwrapped, interpolated, wrapped into [0, 360))."""
    unwrapped = np.unwrap(np.asarray(heading_deg, dtype=np.float64), period=360.0)
    out = np.mod(interpolate(at_ns, stamps_ns, unwrapped), 360.0)
    return np.where(out >= 360.0, 0.0, out)  # mod of a tiny negative number rounds to 360.0


def cumulative_path_m(xy: np.ndarray) -> np.ndarray:
    """(M,) path length from the first position along (M, 2) positions (0 at the first)."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]) if len(xy) else np.zeros(0)


def compass_heading_deg(quaternion_xyzw: np.ndarray) -> np.ndarray:
    """Compass heading of travel (0 = north, 90 = east) of ENU orientations (REP-103: the body's x axis forward).

    The yaw ψ = atan2(2(wz + xy), 1 − 2(y² + z²)) is counter-clockwise from
    east; the heading is 90° − ψ, in [0, 360).
    """
    q = np.asarray(quaternion_xyzw, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = q.T
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    out = np.mod(90.0 - np.degrees(yaw), 360.0)
    return np.where(out >= 360.0, 0.0, out)


def enu_quaternion(heading_deg: np.ndarray) -> np.ndarray:
    """(M, 4) x, y, z, w of a level body heading ``heading_deg`` (compass degrees): the inverse of
    :func:`compass_heading_deg`, for writing test bags."""
    yaw = np.radians(90.0 - np.asarray(heading_deg, dtype=np.float64))
    z, w = np.sin(yaw / 2.0), np.cos(yaw / 2.0)
    return np.column_stack([np.zeros_like(z), np.zeros_like(z), z, w])


# --------------------------------------------------------------------- reading
@contextlib.contextmanager
def open_bag(path: str | os.PathLike[str]) -> Iterator[Any]:
    """An open rosbags ``AnyReader`` of a ROS 1 ``.bag``, a ROS 2 bag folder or a bare ``.db3`` / ``.mcap`` file.

    Raises
    ------
    DataError
        When it is no bag or does not open (one line naming the file and the reason).
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: bag not found")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise DataError(f"{path}: not a ROS 2 bag folder (it has no metadata.yaml); expected a ROS 1 .bag, a ROS 2 "
                        "bag folder, or a .db3 / .mcap file")
    if path.is_file() and path.suffix not in (".bag", ".db3", ".mcap"):
        raise DataError(f"{path}: unknown bag format {path.suffix!r}; expected a ROS 1 .bag, a ROS 2 bag folder, "
                        "or a .db3 / .mcap file")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as exc:  # rosbags, sqlite3 and mcap each raise their own errors on a bad file
        raise DataError(f"{path}: not a readable ROS bag ({_reason(exc)})") from exc
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def bag_topics(reader: Any) -> dict[str, str]:
    """{topic: message type} of an open bag (``pkg/msg/Type`` names, ROS 1 bags included)."""
    return {topic: str(info.msgtype) for topic, info in sorted(reader.topics.items())}


def _listing(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({m})" for t, m in topics.items()) or "none"


def _check_topics(path: Path, topics: BagTopics, present: dict[str, str]) -> None:
    for role, topic in topics.topics():
        flag = _flag(role)
        if topic not in present:
            raise DataError(f"{flag} {topic}: no such topic in {path}; the bag has: {_listing(present)}")
        want = ACCEPTED_TYPES[role.partition(":")[0]]
        if present[topic] not in want:
            raise DataError(f"{flag} {topic}: message type {present[topic]}; expected "
                            f"{' or '.join(w.replace('/msg/', '/') for w in want)}")


def _stamp_ns(msg: Any, bag_ns: int, stamps: str, flag: str, topic: str, index: int) -> int:
    header = getattr(msg, "header", None)
    if stamps == "bag" or header is None:
        return int(bag_ns)
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    if ns == 0:
        raise DataError(f"{flag} {topic}: message {index + 1} has a zero header stamp (never set); give --stamps bag "
                        "to use the times the bag recorded")
    return ns


def read_bag(path: str | os.PathLike[str], topics: BagTopics, stamps: str = "header",
             image_sync_s: float = IMAGE_SYNC_S) -> BagRecording:
    """Read the named topics of a bag: the rows and every stream to interpolate (module docstring).

    Raises
    ------
    DataError
        See the module docstring.
    """
    topics.check()
    if stamps not in STAMPS:
        raise DataError(f"--stamps {stamps!r}: expected one of {', '.join(STAMPS)}")
    if not (np.isfinite(image_sync_s) and image_sync_s >= 0):
        raise DataError(f"--image-sync {image_sync_s!r}: expected seconds >= 0")
    path = Path(path)
    notes: list[str] = []
    with open_bag(path) as reader:
        present = bag_topics(reader)
        _check_topics(path, topics, present)
        if not any(c.msgdef.data for c in reader.connections):
            notes.append("the bag holds no message definitions: decoded with rosbags' latest ROS 2 typestore")
        wanted = {t: role for role, t in topics.topics()}
        raw: dict[str, list[tuple[int, Any]]] = {role: [] for role in wanted.values()}
        counts = dict.fromkeys(wanted.values(), 0)
        conns = [c for c in reader.connections if c.topic in wanted]
        try:
            for conn, bag_ns, data in reader.messages(connections=conns):
                role = wanted[conn.topic]
                index = counts[role]
                counts[role] += 1
                msg = reader.deserialize(data, conn.msgtype)
                stamp = _stamp_ns(msg, bag_ns, stamps, _flag(role), conn.topic, index)
                raw[role].append((stamp, _value(role, msg, conn.topic, index)))
        except DataError:
            raise
        except Exception as exc:  # a message that does not decode: a corrupt bag
            raise DataError(f"{path}: a message does not decode, the bag is damaged ({_reason(exc)})") from exc
    for role, topic in topics.topics():
        if not raw[role]:
            raise DataError(f"{_flag(role)} {topic}: the topic has no message in {path}")
    rows_ns, bits, row_images = _rows(topics, raw, image_sync_s, notes)
    streams: dict[str, Stream] = {}
    for role in ("fix", "imu", "heading", "odom"):
        topic = getattr(topics, role)
        if topic is None:
            continue
        usable = [(t, v) for t, v in raw[role] if v is not None]
        skipped = len(raw[role]) - len(usable)
        if not usable:
            why = {"fix": "every fix has status -1 (no fix) or no finite position",
                   "imu": "no message gives an orientation (orientation_covariance[0] = -1 or a zero quaternion)"}
            raise DataError(f"{FLAGS[role]} {topic}: no usable message ({why.get(role, 'no finite value')})")
        t, v = _sorted_unique(np.array([s for s, _ in usable], dtype=np.int64), np.array([x for _, x in usable]))
        if role == "imu":
            v = compass_heading_deg(v)
        streams[role] = Stream(topic, t, v, len(raw[role]), skipped)
        if skipped:
            what = {"fix": "fixes with status -1 (no fix) or no position", "imu": "IMU messages without orientation",
                    "heading": "headings that are not finite", "odom": "odometry poses that are not finite"}[role]
            notes.append(f"{FLAGS[role]} {topic}: skipped {skipped} of {len(raw[role])} {what}")
    return BagRecording(path=path, topics=topics, rows_ns=rows_ns, bits=bits, row_images=row_images,
                        streams=streams, stamps=stamps, notes=notes)


def _value(role: str, msg: Any, topic: str, index: int) -> Any:
    """The numbers of one message (None: skipped), checked."""
    kind = role.partition(":")[0]
    if kind == "bits":
        data = np.asarray(msg.data).ravel()
        if data.shape != (4,) or not np.isin(data, (0, 1)).all():
            raise DataError(f"--bits-topic {topic}: message {index + 1}: expected 4 values 0/1 [front, right, back, "
                            f"left], got {data.tolist()[:8]}")
        return data.astype(np.uint8)
    if kind == "images":
        return index
    if kind == "fix":
        ll = np.array([msg.latitude, msg.longitude], dtype=np.float64)
        ok = int(msg.status.status) != NO_FIX and bool(on_globe(ll[None])[0])
        return ll if ok else None
    if kind == "imu":
        o = msg.orientation
        q = np.array([o.x, o.y, o.z, o.w], dtype=np.float64)
        known = float(np.asarray(msg.orientation_covariance).ravel()[0]) != -1.0
        return q if known and np.isfinite(q).all() and float(np.dot(q, q)) > 1e-12 else None
    if kind == "heading":
        h = float(msg.data)
        if not np.isfinite(h):
            return None
        h %= 360.0
        return 0.0 if h >= 360.0 else h  # -1e-20 % 360 rounds to 360.0
    p = msg.pose.pose.position  # odom
    xy = np.array([p.x, p.y], dtype=np.float64)
    return xy if np.isfinite(xy).all() else None


def _rows(topics: BagTopics, raw: dict[str, list[tuple[int, Any]]], image_sync_s: float, notes: list[str]
          ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(row stamps, bits, per-view message indices) sorted by stamp."""
    if topics.bits is not None:
        stamps = np.array([t for t, _ in raw["bits"]], dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        return stamps[order], np.array([b for _, b in raw["bits"]], dtype=np.uint8)[order], None
    assert topics.images is not None
    front = np.array([t for t, _ in raw["images:front"]], dtype=np.int64)
    order = np.argsort(front, kind="stable")
    rows, idx = front[order], [np.asarray(order, dtype=np.int64)]
    complete = np.ones(len(rows), dtype=bool)
    tol = round(image_sync_s * 1e9)
    for view in VIEWS[1:]:
        t = np.array([s for s, _ in raw[f"images:{view}"]], dtype=np.int64)
        o = np.argsort(t, kind="stable")
        ts = t[o]
        j = np.clip(np.searchsorted(ts, rows), 1, max(len(ts) - 1, 1))
        lo = np.maximum(j - 1, 0)
        hi = np.minimum(j, len(ts) - 1)
        nearest = np.where(np.abs(ts[lo] - rows) <= np.abs(ts[hi] - rows), lo, hi)
        complete &= np.abs(ts[nearest] - rows) <= tol
        idx.append(o[nearest])
    if not complete.any():
        raise DataError(f"--image-topics: no front image has all three other views within --image-sync "
                        f"{image_sync_s:g} s")
    if not complete.all():
        notes.append(f"--image-topics: dropped {int((~complete).sum())} of {len(rows)} image sets missing a view "
                     f"within --image-sync {image_sync_s:g} s")
    return rows[complete], None, np.column_stack(idx)[complete]


# --------------------------------------------------------------------- assembling
def _seconds(ns: np.ndarray) -> np.ndarray:
    return np.asarray(ns, dtype=np.int64) / 1e9


def kept_rows(rec: BagRecording) -> np.ndarray:
    """(R,) bool: the rows inside the time span of every interpolated stream.

    Raises
    ------
    DataError
        When a stream, or all of them together, do not overlap the rows in time.
    """
    keep = np.ones(len(rec.rows_ns), dtype=bool)
    for role, s in rec.streams.items():
        inside = (rec.rows_ns >= s.stamps_ns[0]) & (rec.rows_ns <= s.stamps_ns[-1])
        if not inside.any():
            raise DataError(f"{FLAGS[role]} {s.topic}: no overlap in time with the rows: the rows span "
                            f"{_seconds(rec.rows_ns[0]):.3f} … {_seconds(rec.rows_ns[-1]):.3f} s, the topic "
                            f"{_seconds(s.stamps_ns[0]):.3f} … {_seconds(s.stamps_ns[-1]):.3f} s (stamps: {rec.stamps})")
        keep &= inside
    if not keep.any():
        raise DataError("no overlap in time: no row lies inside the time span of every stream "
                        f"({', '.join(FLAGS[r] for r in rec.streams)})")
    return keep


def to_sequence(rec: BagRecording, image_paths: Sequence[tuple[Path, Path, Path, Path]] | None = None,
                name: str = "") -> tuple[RecordedSequence, np.ndarray]:
    """The recording as a sequence (rows inside every stream's time span) and the (R,) mask of rows kept.

    ``time`` is the rows' stamps in seconds (the bag's clock, so the results'
    MCAP lines up with the bag). ``image_paths``, when given, are the kept
    rows' views (:func:`kept_rows` tells which rows those are before the
    views are written). Dropped rows are noted in ``rec.notes``.

    Raises
    ------
    DataError
        When no row lies inside the time span of every stream.
    """
    keep = kept_rows(rec)
    if not keep.all():
        rec.notes.append(f"dropped {int((~keep).sum())} of {len(keep)} rows outside the time span of "
                         f"{', '.join(FLAGS[r] for r in rec.streams)} (they cannot be interpolated)")
    at = rec.rows_ns[keep]
    if image_paths is not None and len(image_paths) != len(at):
        raise DataError(f"to_sequence: {len(image_paths)} image sets for {len(at)} rows")
    truth = heading = distance = None
    if "fix" in rec.streams:
        s = rec.streams["fix"]
        truth = interpolate(at, s.stamps_ns, s.values)
    for role in ("imu", "heading"):
        if role in rec.streams:
            s = rec.streams[role]
            heading = interpolate_heading_deg(at, s.stamps_ns, s.values)
    if "odom" in rec.streams:
        s = rec.streams["odom"]
        travelled = interpolate(at, s.stamps_ns, cumulative_path_m(s.values))
        distance = np.concatenate([[0.0], np.maximum(np.diff(travelled), 0.0)])
    seq = RecordedSequence(time_s=_seconds(at), bits=None if rec.bits is None else rec.bits[keep],
                           image_paths=None if image_paths is None else [tuple(map(Path, p)) for p in image_paths],
                           heading_deg=heading, distance_m=distance, truth_latlon=truth, name=name)
    return seq, keep


def summary_lines(rec: BagRecording, seq: RecordedSequence) -> list[str]:
    """What was read, one line per stream, for the command to print."""
    rows = "bits messages" if rec.bits is not None else "image sets"
    out = [f"{seq.n_steps} rows (one per {rows[:-1]}) from {rec.path}; stamps: "
           + ("header stamps (the bag's times for messages without a header)" if rec.stamps == "header"
              else "the times the bag recorded")]
    for role, s in rec.streams.items():
        gaps = np.diff(s.stamps_ns) / 1e9
        widest = f", at most {gaps.max():.3f} s apart" if len(gaps) else ""
        out.append(f"  {FLAGS[role]} {s.topic}: {len(s.stamps_ns)} messages used{widest}")
    return out + [f"  note: {n}" for n in rec.notes]


# --------------------------------------------------------------------- images
def encoded_image(msg: Any, msgtype: str, topic: str, index: int) -> tuple[str, bytes]:
    """(suffix, bytes) of one image message as a file: a compressed image's own JPEG/PNG bytes, a raw one as PNG."""
    if msgtype.endswith("CompressedImage"):
        data = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
        if data[:3] == b"\xff\xd8\xff":
            return ".jpg", data
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return ".png", data
        raise DataError(f"--image-topics {topic}: message {index + 1}: format {msg.format!r} is neither JPEG nor PNG "
                        "data")
    import cv2

    enc = str(msg.encoding).lower()
    if enc not in RAW_ENCODINGS:
        raise DataError(f"--image-topics {topic}: message {index + 1}: encoding {msg.encoding!r}; expected one of "
                        f"{', '.join(RAW_ENCODINGS)}")
    h, w = int(msg.height), int(msg.width)
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "mono16": 1}[enc]
    depth = 2 if enc == "mono16" else 1
    buf = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or int(msg.step) < w * channels * depth or buf.size < h * int(msg.step):
        raise DataError(f"--image-topics {topic}: message {index + 1}: {buf.size} bytes do not hold a {w}×{h} "
                        f"{enc} image of step {msg.step}")
    rows = buf[:h * int(msg.step)].reshape(h, int(msg.step))[:, :w * channels * depth]
    if depth == 2:
        img = rows.copy().view(">u2" if msg.is_bigendian else "<u2").astype(np.uint16).reshape(h, w)
    else:
        img = rows.reshape(h, w, channels) if channels > 1 else rows.reshape(h, w)
    convert = {"rgb8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR}.get(enc)
    if convert is not None:
        img = cv2.cvtColor(np.ascontiguousarray(img), convert)
    ok, png = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise DataError(f"--image-topics {topic}: message {index + 1}: could not be encoded as PNG")
    return ".png", png.tobytes()


def write_views(rec: BagRecording, keep: np.ndarray, folder: Path) -> list[tuple[Path, Path, Path, Path]]:
    """Write the kept rows' four views as ``<row>_<view>.<jpg|png>`` into ``folder`` (atomically, file by file).

    A second pass over the image topics only, so the images are never all held in memory.
    """
    from maps.atomic import atomic_path

    assert rec.row_images is not None and rec.topics.images is not None
    chosen = rec.row_images[keep]
    wanted: dict[tuple[int, int], list[int]] = {}
    for row, per_view in enumerate(chosen):
        for v, i in enumerate(per_view):
            wanted.setdefault((v, int(i)), []).append(row)
    paths: list[list[Path | None]] = [[None] * 4 for _ in range(len(chosen))]
    view_of = {t: v for v, t in enumerate(rec.topics.images)}
    counts = [0, 0, 0, 0]
    with open_bag(rec.path) as reader:
        conns = [c for c in reader.connections if c.topic in view_of]
        try:
            for conn, _, data in reader.messages(connections=conns):
                v = view_of[conn.topic]
                index, counts[v] = counts[v], counts[v] + 1
                rows = wanted.get((v, index))
                if not rows:
                    continue
                suffix, blob = encoded_image(reader.deserialize(data, conn.msgtype), conn.msgtype, conn.topic, index)
                for row in rows:
                    target = folder / f"{row:06d}_{VIEWS[v]}{suffix}"
                    with atomic_path(target) as tmp:
                        tmp.write_bytes(blob)
                    paths[row][v] = target
        except DataError:
            raise
        except Exception as exc:  # a message that does not decode: a corrupt bag
            raise DataError(f"{rec.path}: an image message does not decode, the bag is damaged "
                            f"({_reason(exc)})") from exc
    out = []
    for row, p in enumerate(paths):
        if any(x is None for x in p):
            raise DataError(f"{rec.path}: row {row + 1}: an image message went missing on the second read")
        out.append(tuple(p))  # type: ignore[arg-type]
    return out  # type: ignore[return-value]
