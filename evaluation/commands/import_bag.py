"""``mapfilter import-bag``: a ROS 1 / ROS 2 bag → one sequence file (``docs/sequences.md``) for trial and localise.

The reading, interpolation and conventions are :mod:`evaluation.robots.bags`'s;
``docs/robots.md`` walks through a recording from a ROS 2 robot to Foxglove.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from evaluation.arguments import ArgType, existing_path, non_negative_float
from evaluation.dense.sequence_files import SUFFIXES, write_sequence
from evaluation.outputs import OutputFile, declare_folder
from evaluation.robots.bags import IMAGE_SYNC_S, STAMPS, BagTopics, kept_rows, read_bag, summary_lines, to_sequence

NAME = "import-bag"
HELP = ("Import a ROS bag (ROS 1 .bag, ROS 2 sqlite3 or MCAP) as a sequence file: one row per bits message or image "
        "set, the other topics interpolated at its stamp.")


def _sequence_file(text: str) -> OutputFile:
    if not text.strip() or Path(text).suffix.lower() not in SUFFIXES:
        raise ValueError(text)
    return OutputFile(text)


sequence_file = ArgType(_sequence_file, f"a sequence file to write ({', '.join(SUFFIXES)})", "sequence file")


def _topic(text: str) -> str:
    if not text.strip() or any(c.isspace() for c in text):
        raise ValueError(text)
    return text


topic = ArgType(_topic, "a topic name (e.g. /gps/fix)", "topic")


def views_folder(out: str | Path) -> Path:
    """Where the views of an image bag go: ``<out name without suffix>_views/`` beside the sequence file."""
    out = Path(out)
    return out.with_name(f"{out.name.split('.')[0]}_views")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter import-bag``."""
    p.add_argument("bag", type=existing_path, metavar="BAG",
                   help="a ROS 1 .bag, a ROS 2 bag folder (sqlite3 or MCAP storage), or a bare .db3 / .mcap file")
    p.add_argument("--out", type=sequence_file, required=True, metavar="FILE",
                   help="the sequence file to write (.csv, .jsonl); image views go to FILE_views/ beside it")
    rows = p.add_mutually_exclusive_group(required=True)
    rows.add_argument("--bits-topic", type=topic, metavar="T",
                      help="std_msgs/UInt8MultiArray (or Int8/Int32/UInt32) of [front, right, back, left]: one row "
                           "per message")
    rows.add_argument("--image-topics", type=topic, nargs=4, metavar=("F", "R", "B", "L"),
                      help="sensor_msgs/CompressedImage or Image topics of the front, right, back and left views: "
                           "one row per image set")
    p.add_argument("--fix-topic", type=topic, metavar="T",
                   help="sensor_msgs/NavSatFix: the truth (lat, lon); status -1 (no fix) is skipped")
    p.add_argument("--odom-topic", type=topic, metavar="T",
                   help="nav_msgs/Odometry: distance_m, the path length of its poses between rows")
    heading = p.add_mutually_exclusive_group()
    heading.add_argument("--imu-topic", type=topic, metavar="T",
                         help="sensor_msgs/Imu orientation (ENU, REP-103): heading_deg, the compass heading of travel")
    heading.add_argument("--heading-topic", type=topic, metavar="T",
                         help="std_msgs/Float64 compass degrees (0 = north, 90 = east): heading_deg")
    p.add_argument("--stamps", default="header", choices=STAMPS,
                   help="header: a message's header stamp (the bag's time for messages without a header; default); "
                        "bag: the time the bag recorded every message")
    p.add_argument("--image-sync", type=non_negative_float, default=IMAGE_SYNC_S, metavar="S",
                   help=f"--image-topics: the other views' images within S seconds of the front one's "
                        f"(default {IMAGE_SYNC_S:g})")


def run(args: argparse.Namespace) -> int:
    """Read the bag, interpolate, write the sequence (and the views) atomically."""
    topics = BagTopics(bits=args.bits_topic, images=tuple(args.image_topics) if args.image_topics else None,
                       fix=args.fix_topic, odom=args.odom_topic, imu=args.imu_topic, heading=args.heading_topic)
    topics.check()
    folder = declare_folder(views_folder(args.out), "--out") if topics.images else None  # before any work
    rec = read_bag(args.bag, topics, args.stamps, args.image_sync)
    keep = kept_rows(rec)
    images = None
    if folder is not None:
        from evaluation.robots.bags import write_views

        images = write_views(rec, keep, folder)
    seq, _ = to_sequence(rec, images, name=Path(args.out).name.split(".")[0])
    write_sequence(args.out, seq)
    for line in summary_lines(rec, seq):
        print(line)
    columns = ["time", "bits" if seq.bits is not None else "images"] + [
        name for name, value in (("heading_deg", seq.heading_deg), ("distance_m", seq.distance_m),
                                 ("lat/lon", seq.truth_latlon)) if value is not None]
    print(f"wrote {args.out} ({', '.join(columns)})" + (f" and {len(images) * 4} views in {folder}" if images else ""))
    return 0
