"""Test bags written with rosbags' own writers from a recorded route (ROS 1 .bag, ROS 2 sqlite3 and MCAP storage).

The streams a robot would record, each at its own rate:

* the bits (``std_msgs/UInt8MultiArray``, no header: stamped by the bag's time) or the four views
  (``sensor_msgs/CompressedImage`` or ``Image``) at the route's rows;
* ``sensor_msgs/NavSatFix`` and ``sensor_msgs/Imu`` at ``rate`` × the rows' rate (the first of each
  interval's samples at the row's own stamp, the others between, on the straight line / the short way
  round between the rows' values) — or ``std_msgs/Float64`` compass headings instead of the IMU;
* ``nav_msgs/Odometry`` at ``odom_rate`` × the rows' rate, *not* at the rows' stamps (a phase offset),
  along a curved path: each sample turns the direction of travel, and the path length between the
  samples is exactly the distance the route travels (``distance_m``) in that time, so the path length
  between two rows is the route's distance wherever the speed is constant across a row (true of every
  route whose clock is its distance at a fixed speed, as the StreetLearn converter's is).

Stamps are nanoseconds from ``base_ns`` (a 2023 epoch): ``base_ns + round(time_s · 1e9)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from evaluation.dense.sequence_files import RecordedSequence
from evaluation.robots.bags import enu_quaternion

BASE_NS = 1_700_000_000_000_000_000
TOPICS = {"bits": "/bsd/bits", "fix": "/gps/fix", "imu": "/imu/data", "odom": "/odom", "heading": "/compass",
          "images": ("/cam/front/image", "/cam/right/image", "/cam/back/image", "/cam/left/image")}


def _types(storage: str) -> tuple[Any, Any, Any]:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if storage == "ros1" else Stores.ROS2_HUMBLE)
    ser = ts.serialize_ros1 if storage == "ros1" else ts.serialize_cdr
    return ts, ts.types, ser


def _ns(time_s: np.ndarray | float) -> np.ndarray:
    return BASE_NS + np.round(np.asarray(time_s, dtype=np.float64) * 1e9).astype(np.int64)


def _sample_times(time_s: np.ndarray, rate: int, phase: float) -> np.ndarray:
    """``rate`` samples per row interval at fractions (k + phase) / rate, one more past the last row (and, with a
    phase, one before the first), so that every row lies inside the samples' span."""
    t = [time_s[i] + (k + phase) / rate * (time_s[i + 1] - time_s[i])
         for i in range(len(time_s) - 1) for k in range(rate)]
    before = [time_s[0] - (1.0 - phase) / rate * (time_s[1] - time_s[0])] if phase else []
    return np.array(before + t + [time_s[-1] + phase / rate * (time_s[-1] - time_s[-2])])


def _along(time_s: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The rows' values taken straight from row to row at times ``t`` (continued straight past the ends)."""
    v = np.asarray(values, dtype=np.float64)
    out = np.interp(t, time_s, v)
    lo, hi = t < time_s[0], t > time_s[-1]
    out[lo] = v[0] + (t[lo] - time_s[0]) * (v[1] - v[0]) / (time_s[1] - time_s[0])
    out[hi] = v[-1] + (t[hi] - time_s[-1]) * (v[-1] - v[-2]) / (time_s[-1] - time_s[-2])
    exact = np.searchsorted(time_s, t)
    hit = (exact < len(time_s)) & (time_s[np.minimum(exact, len(time_s) - 1)] == t)
    out[hit] = v[exact[hit]]  # a sample at a row's own stamp holds the row's value exactly
    return out


def odometry_path(seq: RecordedSequence, rate: int = 10, phase: float = 0.37, turn_deg: float = 8.0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, xy, yaw) of odometry poses along a curved path whose length follows the route's distance."""
    t_rows = np.asarray(seq.time_s, dtype=np.float64)
    travelled = np.concatenate([[0.0], np.cumsum(np.asarray(seq.distance_m, dtype=np.float64)[1:])])
    times = [t_rows[0] - phase / rate * (t_rows[1] - t_rows[0])]
    for i in range(len(t_rows) - 1):
        times += [t_rows[i] + (k + phase) / rate * (t_rows[i + 1] - t_rows[i]) for k in range(rate)]
    times.append(t_rows[-1] + phase / rate * (t_rows[-1] - t_rows[-2]))
    times = np.array(times)
    s = np.interp(times, t_rows, travelled, left=np.nan, right=np.nan)
    first_speed = travelled[1] / (t_rows[1] - t_rows[0])
    last_speed = (travelled[-1] - travelled[-2]) / (t_rows[-1] - t_rows[-2])
    s[0] = -(t_rows[0] - times[0]) * first_speed
    s[-1] = travelled[-1] + (times[-1] - t_rows[-1]) * last_speed
    yaw = np.radians(turn_deg) * np.arange(len(times)) + 0.6 * np.sin(np.arange(len(times)) / 9.0)
    steps = np.diff(s)
    xy = np.vstack([[0.0, 0.0], np.cumsum(np.column_stack([steps * np.cos(yaw[:-1]), steps * np.sin(yaw[:-1])]),
                                          axis=0)])
    return times, xy, yaw


def _header(T: Any, storage: str, ns: int, frame: str) -> Any:
    stamp = T["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
    kw = {"seq": 0} if storage == "ros1" else {}
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **kw)


def write_bag(path: Path, seq: RecordedSequence, storage: str = "mcap", rate: int = 5, odom_rate: int = 10,
              heading: str = "imu", images: list[tuple[np.ndarray, ...]] | None = None, image_kind: str = "jpeg",
              no_fix_every: int = 0, bits_type: str = "std_msgs/msg/UInt8MultiArray", phase: float = 0.0,
              fix_offset_s: float = 0.0) -> Path:
    """Write ``seq`` (bits or ``images``: per row four BGR arrays) as a bag; returns the bag's path.

    ``storage``: ``ros1`` (``path`` ends ``.bag``), ``sqlite3`` or ``mcap`` (``path``: the ROS 2 bag
    folder). ``heading``: ``imu``, ``float64`` or ``none``. ``phase``: the fixes' and headings' samples
    at fractions (k + phase) / rate of each interval (0: the first at the row's stamp). ``no_fix_every``:
    every n-th fix is a wild position with status -1 (no fix), which the import must skip.
    ``fix_offset_s`` shifts the fixes' stamps (a clock that does not overlap the rows').
    """
    ts, T, ser = _types(storage)
    out: list[tuple[int, str, str, Any]] = []  # (bag ns, topic, type, message)
    rows_ns = _ns(seq.time_s)
    if images is None:
        arr, lay = T[bits_type], T["std_msgs/msg/MultiArrayLayout"]
        dtype = {"UInt8": np.uint8, "Int8": np.int8, "Int32": np.int32, "UInt32": np.uint32}[
            bits_type.rsplit("/", 1)[1].removesuffix("MultiArray")]
        for ns, b in zip(rows_ns, seq.bits):
            out.append((int(ns), TOPICS["bits"], bits_type,
                        arr(layout=lay(dim=[], data_offset=0), data=np.asarray(b, dtype=dtype))))
    else:
        for ns, views in zip(rows_ns, images):
            for topic, img in zip(TOPICS["images"], views):
                h = _header(T, storage, int(ns), topic.split("/")[2])
                if image_kind == "raw":
                    msg = T["sensor_msgs/msg/Image"](header=h, height=img.shape[0], width=img.shape[1],
                                                     encoding="bgr8", is_bigendian=0, step=img.shape[1] * 3,
                                                     data=np.ascontiguousarray(img).reshape(-1))
                    out.append((int(ns) + 1000, topic, "sensor_msgs/msg/Image", msg))
                else:
                    _, enc = cv2.imencode(".jpg" if image_kind == "jpeg" else ".png", img)
                    msg = T["sensor_msgs/msg/CompressedImage"](header=h, format=image_kind, data=enc.reshape(-1))
                    out.append((int(ns) + 1000, topic, "sensor_msgs/msg/CompressedImage", msg))
    t_rows = np.asarray(seq.time_s, dtype=np.float64)
    t = _sample_times(t_rows, rate, phase)
    fix_ns = _ns(t)
    at_row = np.isin(fix_ns, rows_ns)
    if seq.truth_latlon is not None:
        ll = np.column_stack([_along(t_rows, seq.truth_latlon[:, c], t) for c in (0, 1)])
        Fix, St = T["sensor_msgs/msg/NavSatFix"], T["sensor_msgs/msg/NavSatStatus"]
        for j, (ns, p) in enumerate(zip(_ns(t + fix_offset_s), ll)):
            status = 0
            if no_fix_every and not at_row[j] and j % no_fix_every == 0:
                status, p = -1, p + 0.01  # a wild fix the receiver itself flags as no fix
            out.append((int(ns) + 2000, TOPICS["fix"], "sensor_msgs/msg/NavSatFix",
                        Fix(header=_header(T, storage, int(ns), "gps"), status=St(status=status, service=1),
                            latitude=float(p[0]), longitude=float(p[1]), altitude=12.0,
                            position_covariance=np.eye(3).reshape(-1) * 4.0, position_covariance_type=2)))
    if seq.heading_deg is not None and heading != "none":
        h = np.asarray(seq.heading_deg, dtype=np.float64)
        hh = np.mod(_along(t_rows, np.unwrap(h, period=360.0), t), 360.0)
        hh[at_row] = h[np.searchsorted(rows_ns, fix_ns[at_row])]
        if heading == "imu":
            Imu, Q, V = T["sensor_msgs/msg/Imu"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
            for ns, q in zip(fix_ns, enu_quaternion(hh)):
                out.append((int(ns) + 3000, TOPICS["imu"], "sensor_msgs/msg/Imu",
                            Imu(header=_header(T, storage, int(ns), "imu"),
                                orientation=Q(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
                                orientation_covariance=np.zeros(9), angular_velocity=V(x=0.0, y=0.0, z=0.0),
                                angular_velocity_covariance=np.zeros(9), linear_acceleration=V(x=0.0, y=0.0, z=9.8),
                                linear_acceleration_covariance=np.zeros(9))))
        else:
            F64 = T["std_msgs/msg/Float64"]
            for ns, v in zip(fix_ns, hh):
                out.append((int(ns), TOPICS["heading"], "std_msgs/msg/Float64", F64(data=float(v))))
    if seq.distance_m is not None:
        times, xy, yaw = odometry_path(seq, odom_rate)
        Odom, P = T["nav_msgs/msg/Odometry"], T["geometry_msgs/msg/Point"]
        Pose, PwC = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
        Tw, TwC = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
        Q, V = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
        for ns, p, a in zip(_ns(times), xy, yaw):
            pose = Pose(position=P(x=float(p[0]), y=float(p[1]), z=0.0),
                        orientation=Q(x=0.0, y=0.0, z=float(np.sin(a / 2)), w=float(np.cos(a / 2))))
            twist = Tw(linear=V(x=1.4, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0))
            out.append((int(ns) + 4000, TOPICS["odom"], "nav_msgs/msg/Odometry",
                        Odom(header=_header(T, storage, int(ns), "odom"), child_frame_id="base_link",
                             pose=PwC(pose=pose, covariance=np.zeros(36)),
                             twist=TwC(twist=twist, covariance=np.zeros(36)))))
    _write(path, storage, ts, ser, out)
    return path


def _write(path: Path, storage: str, ts: Any, ser: Any, out: list[tuple[int, str, str, Any]]) -> None:
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    path.parent.mkdir(parents=True, exist_ok=True)
    if storage == "ros1":
        writer: Any = Writer1(path)
    else:
        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        conns: dict[str, Any] = {}
        for _, topic, msgtype, _ in out:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        for ns, topic, msgtype, msg in sorted(out, key=lambda r: r[0]):
            writer.write(conns[topic], ns, ser(msg, msgtype))


def bag_path(folder: Path, storage: str, name: str = "walk") -> Path:
    """Where a bag of ``storage`` goes: ``<name>.bag`` for ROS 1, the folder ``<name>`` for ROS 2."""
    return folder / (f"{name}.bag" if storage == "ros1" else name)


def route_sequence(n: int = 30, seed: int = 0, speed_m_s: float = 1.4) -> RecordedSequence:
    """A walk the project generates: dense virtual-user steps on the synthetic city, bits through BSDModel(0.9).

    The clock is the distance at ``speed_m_s`` (like the StreetLearn converter's).
    """
    from evaluation.simulate import dense_walks
    from maps.geodesy import haversine_m
    from maps.synthetic import synthetic_city
    from observation_models.bsd import BSDModel

    graph = synthetic_city(seed=2, spacing=2.0)
    rng = np.random.default_rng(seed)
    walk = dense_walks(graph, 1, n, rng)[0]
    ll = np.asarray(walk["latlon"], dtype=np.float64)
    d = np.concatenate([[0.0], haversine_m(ll[:-1], ll[1:])])
    bits = BSDModel(0.9).simulate_many(walk["states"], graph, rng).astype(np.uint8)
    heading = np.mod(graph.heading[walk["states"]], 360.0)
    return RecordedSequence(time_s=np.cumsum(d) / speed_m_s, bits=bits, heading_deg=heading, distance_m=d,
                            truth_latlon=ll, name="walk")


def city_xy_to_latlon(xy: np.ndarray, lat0: float = 40.70, lon0: float = -74.00) -> np.ndarray:
    """Metres east/north on tests/_osm_city.py's hand-made city → latitude/longitude (its own formula)."""
    from _osm_city import R_EARTH

    xy = np.asarray(xy, dtype=np.float64)
    return np.column_stack([lat0 + np.degrees(xy[:, 1] / R_EARTH),
                            lon0 + np.degrees(xy[:, 0] / (R_EARTH * np.cos(np.radians(lat0))))])


CITY_LEGS = [((5.0, 98.5), (195.0, 98.5), 90.0), ((201.5, 105.0), (201.5, 295.0), 0.0),
             ((195.0, 301.5), (105.0, 301.5), 270.0)]  # east on Street 1, north up Avenue 2, west on Street 3


def city_path_xy(step_m: float = 8.0, legs: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(xy, compass heading) every ``step_m`` along straight legs ((x0, y0), (x1, y1), heading) of the hand-made
    city (default :data:`CITY_LEGS`, 1.5 m right of the centrelines, where a walker would be)."""
    pts, heading = [], []
    legs = CITY_LEGS if legs is None else legs
    for (x0, y0), (x1, y1), h in legs:
        n = round(float(np.hypot(x1 - x0, y1 - y0)) / step_m) + 1
        f = np.linspace(0.0, 1.0, n)
        pts.append(np.column_stack([x0 + f * (x1 - x0), y0 + f * (y1 - y0)]))
        heading += [h] * n
    return np.vstack(pts), np.array(heading)


def city_route(seed: int = 4, step_m: float = 8.0, speed_m_s: float = 1.4) -> RecordedSequence:
    """A walk on the hand-made city (:func:`city_path_xy`) with random bits, its clock the distance at a fixed speed."""
    from maps.geodesy import haversine_m

    xy, heading = city_path_xy(step_m)
    ll = city_xy_to_latlon(xy)
    d = np.concatenate([[0.0], haversine_m(ll[:-1], ll[1:])])
    bits = np.random.default_rng(seed).integers(0, 2, (len(ll), 4)).astype(np.uint8)
    return RecordedSequence(time_s=np.cumsum(d) / speed_m_s, bits=bits, heading_deg=heading, distance_m=d,
                            truth_latlon=ll, name="city")
