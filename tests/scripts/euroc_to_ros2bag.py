#!/usr/bin/env python3
"""Writes a ROS 2 bag (MCAP storage, CDR messages) from a EuRoC folder with
the `rosbags` package, the reference implementation isfm's reader is tested
against: sensor_msgs/msg/Imu from mav0/imu0/data.csv and, for each camera
asked, sensor_msgs/msg/Image (mono8) or sensor_msgs/msg/CompressedImage
(the PNG file as it is) from mav0/cam<N>/data.csv.

Header stamps are the EuRoC stamps; log times are the stamps plus a
transport delay (--log-delay-ms), as a recorder on the vehicle would log
them, so that a reader that took log time for sensor time would be seen.

Usage: euroc_to_ros2bag.py --dataset DIR --out BAG [--image raw|png]
       [--cams 0] [--big-endian] [--imu-span all|images] [--truncate-imu INDEX]
"""

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
from PIL import Image as PilImage
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def rows(path):
    """The data rows of a EuRoC csv (comment lines start with '#')."""
    with open(path, newline="") as f:
        for row in csv.reader(f):
            if row and not row[0].lstrip().startswith("#"):
                yield [c.strip() for c in row]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path, help="the bag folder (must not exist)")
    ap.add_argument("--image", choices=["raw", "png"], default="raw")
    ap.add_argument("--cams", default="0", help="cameras, comma-separated")
    ap.add_argument("--big-endian", action="store_true", help="big-endian CDR payloads")
    ap.add_argument(
        "--imu-span",
        choices=["all", "images"],
        default="all",
        help="every IMU row, or only those within 0.1 s of the images",
    )
    ap.add_argument("--log-delay-ms", type=float, default=3.0)
    ap.add_argument(
        "--truncate-imu",
        type=int,
        action="append",
        default=[],
        metavar="INDEX",
        help="cut the INDEX-th IMU message (from 0) to half its bytes: a damaged message",
    )
    a = ap.parse_args()

    mav0 = a.dataset / "mav0" if (a.dataset / "mav0").is_dir() else a.dataset
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Imu = ts.types["sensor_msgs/msg/Imu"]
    Image = ts.types["sensor_msgs/msg/Image"]
    CompressedImage = ts.types["sensor_msgs/msg/CompressedImage"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Vector3 = ts.types["geometry_msgs/msg/Vector3"]
    Quaternion = ts.types["geometry_msgs/msg/Quaternion"]
    little = not a.big_endian
    delay_ns = int(round(a.log_delay_ms * 1e6))

    def header(stamp_ns, frame):
        return Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame)

    cams = [int(c) for c in a.cams.split(",") if c]
    images = {c: [(int(r[0]), r[1]) for r in rows(mav0 / f"cam{c}" / "data.csv")] for c in cams}
    stamps = [s for c in cams for s, _ in images[c]]
    lo, hi = (min(stamps) - 10**8, max(stamps) + 10**8) if stamps else (None, None)

    out = []  # (log time, connection name, payload)
    zeros = np.zeros(9, dtype=np.float64)
    # ROS's convention for an IMU that gives no orientation.
    no_orientation = zeros.copy()
    no_orientation[0] = -1.0
    imu_index = 0
    for r in rows(mav0 / "imu0" / "data.csv"):
        t = int(r[0])
        if a.imu_span == "images" and lo is not None and not lo <= t <= hi:
            continue
        w = [float(x) for x in r[1:4]]
        acc = [float(x) for x in r[4:7]]
        msg = Imu(
            header=header(t, "imu0"),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation,
            angular_velocity=Vector3(x=w[0], y=w[1], z=w[2]),
            angular_velocity_covariance=zeros,
            linear_acceleration=Vector3(x=acc[0], y=acc[1], z=acc[2]),
            linear_acceleration_covariance=zeros,
        )
        data = bytes(ts.serialize_cdr(msg, Imu.__msgtype__, little_endian=little))
        if imu_index in a.truncate_imu:
            data = data[: len(data) // 2]
        imu_index += 1
        out.append((t + delay_ns, "imu", data))
    for c in cams:
        for t, name in images[c]:
            path = mav0 / f"cam{c}" / "data" / name
            if a.image == "png":
                msg = CompressedImage(
                    header=header(t, f"cam{c}"),
                    format="mono8; png compressed ",
                    data=np.frombuffer(path.read_bytes(), dtype=np.uint8),
                )
                kind = CompressedImage.__msgtype__
            else:
                pixels = np.asarray(PilImage.open(path).convert("L"), dtype=np.uint8)
                h, w = pixels.shape
                msg = Image(
                    header=header(t, f"cam{c}"),
                    height=h,
                    width=w,
                    encoding="mono8",
                    is_bigendian=0,
                    step=w,
                    data=pixels.reshape(-1),
                )
                kind = Image.__msgtype__
            data = ts.serialize_cdr(msg, kind, little_endian=little)
            out.append((t + delay_ns, f"cam{c}", bytes(data)))
    out.sort(key=lambda m: m[0])

    with Writer(a.out, version=8, storage_plugin=StoragePlugin.MCAP) as bag:
        conns = {"imu": bag.add_connection("/imu0", Imu.__msgtype__, typestore=ts)}
        for c in cams:
            if a.image == "png":
                conns[f"cam{c}"] = bag.add_connection(
                    f"/cam{c}/image_raw/compressed", CompressedImage.__msgtype__, typestore=ts
                )
            else:
                conns[f"cam{c}"] = bag.add_connection(f"/cam{c}/image_raw", Image.__msgtype__, typestore=ts)
        for t, conn, data in out:
            bag.write(conns[conn], t, data)
    print(f"{a.out}: {len(out)} messages", file=sys.stderr)


if __name__ == "__main__":
    main()
