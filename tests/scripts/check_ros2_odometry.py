#!/usr/bin/env python3
"""Checks isfm's ROS 2 output with the `rosbags` package, a reference that
knows nothing of isfm: every nav_msgs/msg/Odometry and tf2_msgs/msg/TFMessage
payload is deserialised by rosbags' CDR deserialiser (ROS 2 Humble types) and
compared with the isfm states it came from, which this script turns into ROS
conventions itself, with numpy, from REP-103/REP-105 and the
geometry_msgs definitions:

- pose in the header frame (isfm's world): position as it is, orientation
  x y z w, covariance (x y z, rotation about the fixed x y z axes), so
  isfm's body-frame rotation error dtheta becomes R @ dtheta;
- twist in child_frame_id (the IMU): linear = R^T v_world, angular as it
  is; covariance of (R^T v, omega) over (dtheta, v, omega);
- /tf: odom -> imu, the same pose; /tf_static: imu -> cam<n> from each
  camera's body_from_camera;
- /points (sensor_msgs/msg/PointCloud2, with --points): each cloud is read
  through the field table it carries (name, offset, datatype), not a layout
  assumed here, and must hold, in order, every point of the isfm point set
  of its stamp whose position is finite in float32: x y z, log_depth_sigma,
  track_id modulo 2^32 and camera.

The covariance mapping is checked twice: against the linearisation to
1e-9, and by sampling (the state perturbed on the manifold, R = R_hat
Exp(dtheta), the ROS quantities computed from each sample), which knows
no Jacobian at all.

Input: --states FILE (isfm states as JSON, serde's field names), optionally
--points FILE (isfm point sets as JSON), and either --payloads DIR (files
odom-*.cdr, tf-*.cdr, tf_static-*.cdr, points-*.cdr: raw Zenoh payloads) or
--bag FILE.mcap (a ROS 2 bag with /odom, /tf, /tf_static, /points).
Prints one JSON line of counts; exits 1 with the reason on any mismatch.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

ODOM = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
CLOUD = "sensor_msgs/msg/PointCloud2"
# sensor_msgs/msg/PointField's datatypes as numpy types (little endian).
POINT_TYPES = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}
TOL = 1e-9


def fail(msg):
    print(f"check_ros2_odometry: {msg}", file=sys.stderr)
    sys.exit(1)


def rot(q):
    """Rotation matrix of a unit quaternion given as (w, x, y, z)."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def skew(a):
    return skews(np.asarray(a, float)[None, :])[0]


def skews(a):
    """Skew matrices of the rows of a (n x 3)."""
    z = np.zeros(len(a))
    return np.stack(
        [np.stack([z, -a[:, 2], a[:, 1]], 1), np.stack([a[:, 2], z, -a[:, 0]], 1),
         np.stack([-a[:, 1], a[:, 0], z], 1)],
        1,
    )


def exp_so3(w):
    """Rodrigues' formula for each row of w (n x 3)."""
    t = np.linalg.norm(w, axis=1)[:, None, None]
    k = skews(w)
    t = np.maximum(t, 1e-12)
    return np.eye(3) + np.sin(t) / t * k + (1 - np.cos(t)) / t**2 * (k @ k)


def log_so3(r):
    """The rotation vector of each matrix of r (n x 3 x 3)."""
    c = np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)
    t = np.arccos(c)
    v = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], 1)
    f = np.where(t < 1e-12, 0.5, t / (2 * np.sin(np.maximum(t, 1e-12))))
    return v * f[:, None]


def quat(d):
    return np.array([d["w"], d["x"], d["y"], d["z"]], dtype=float)


def close(what, got, want, tol=TOL):
    got, want = np.asarray(got, float), np.asarray(want, float)
    err = np.max(np.abs(got - want)) if got.size else 0.0
    if not err <= tol * max(1.0, np.max(np.abs(want))):
        fail(f"{what}: got {got.tolist()}, want {want.tolist()} (max error {err})")
    return err


def same_rotation(what, xyzw, wxyz):
    q = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
    want = wxyz / np.linalg.norm(wxyz)
    # q and -q are one rotation; isfm keeps the sign it was given.
    close(what, q, want)


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def expected(state):
    """The ROS pose and twist and their covariances for one isfm state."""
    r = rot(quat(state["world_from_body"]["rotation"]))
    v_w = np.array(state["velocity_world_m_s"])
    v_b = r.T @ v_w
    cov = state["covariance"]
    n = cov["dim"]
    if n < 12 or len(cov["data"]) != n * n:
        return r, v_b, None, None, None
    sigma = np.array(cov["data"]).reshape(n, n)[:12, :12]
    # isfm's order: dtheta (body), p (world), v (world), omega (body).
    jp = np.zeros((6, 12))
    jp[0:3, 3:6] = np.eye(3)
    jp[3:6, 0:3] = r
    jt = np.zeros((6, 12))
    jt[0:3, 0:3] = skew(v_b)
    jt[0:3, 6:9] = r.T
    jt[3:6, 9:12] = np.eye(3)
    return r, v_b, jp @ sigma @ jp.T, jt @ sigma @ jt.T, sigma


def sampled(state, sigma, rng, n=200_000):
    """Pose and twist covariances of the ROS quantities over samples of the
    state's error, with no linearisation of the mapping."""
    r_hat = rot(quat(state["world_from_body"]["rotation"]))
    p_hat = np.array(state["world_from_body"]["translation"])
    v_hat = np.array(state["velocity_world_m_s"])
    w_hat = np.array(state["angular_velocity_body_rad_s"])
    d = rng.multivariate_normal(np.zeros(12), sigma, size=n)
    r = r_hat @ exp_so3(d[:, 0:3])
    pose = np.hstack([p_hat + d[:, 3:6], log_so3(r @ r_hat.T)])
    v_body = np.einsum("nji,nj->ni", r, v_hat + d[:, 6:9])
    twist = np.hstack([v_body, w_hat + d[:, 9:12]])
    return np.cov(pose.T), np.cov(twist.T)


def cloud_points(m):
    """The points of a PointCloud2 as a numpy structured array, laid out
    by the message's own field table."""
    if m.is_bigendian:
        fail("a big-endian cloud")
    if m.height * m.row_step != len(m.data) or m.row_step != m.width * m.point_step:
        fail(f"cloud sizes: {m.height} x {m.width}, step {m.point_step}, row "
             f"{m.row_step}, {len(m.data)} bytes")
    dtype = np.dtype({
        "names": [f.name for f in m.fields],
        "formats": [POINT_TYPES[f.datatype] for f in m.fields],
        "offsets": [f.offset for f in m.fields],
        "itemsize": m.point_step,
    })
    return np.frombuffer(np.asarray(m.data, dtype=np.uint8).tobytes(), dtype=dtype)


def check_clouds(clouds, sets, frame):
    """Each cloud against the isfm point set of its stamp; the point sets
    matched and the points left out for a non-finite position."""
    by_stamp = {p["stamp_ns"]: p for p in sets}
    matched, left_out = set(), 0
    for m in clouds:
        t = stamp_ns(m.header)
        want = by_stamp.get(t)
        if want is None:
            fail(f"a PointCloud2 stamped {t} matches no point set sent")
        if m.header.frame_id != frame:
            fail(f"PointCloud2 frame {m.header.frame_id!r}, want {frame!r}")
        if not m.is_dense:
            fail(f"{t}: a cloud that says it holds invalid points")
        with np.errstate(over="ignore", invalid="ignore"):
            pts = [p for p in want["points"]
                   if np.all(np.isfinite(np.float32(p["position_world_m"])))]
        left_out += len(want["points"]) - len(pts)
        got = cloud_points(m)
        if len(got) != len(pts):
            fail(f"{t}: {len(got)} points in the cloud, {len(pts)} finite points sent")
        if pts:
            pos = np.array([p["position_world_m"] for p in pts], dtype=np.float32)
            close(f"{t} cloud xyz", np.stack([got["x"], got["y"], got["z"]], 1), pos, 1e-7)
            close(f"{t} cloud log_depth_sigma", got["log_depth_sigma"],
                  np.float32([p["log_depth_sigma"] for p in pts]), 1e-7)
            if list(got["track_id"]) != [p["track_id"] % 2**32 for p in pts]:
                fail(f"{t}: track ids {list(got['track_id'])}")
            if list(got["camera"]) != [p["camera"] for p in pts]:
                fail(f"{t}: cameras {list(got['camera'])}")
        matched.add(t)
    return len(matched), left_out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", required=True, type=Path)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--payloads", type=Path)
    src.add_argument("--bag", type=Path)
    ap.add_argument("--odom-frame", default="odom")
    ap.add_argument("--body-frame", default="imu")
    ap.add_argument("--camera-prefix", default="cam")
    ap.add_argument("--sampled", type=int, default=1, help="states checked by sampling")
    ap.add_argument("--points", type=Path, help="isfm point sets (JSON) the clouds came from")
    a = ap.parse_args()

    ts = get_typestore(Stores.ROS2_HUMBLE)
    states = {s["stamp_ns"]: s for s in json.loads(a.states.read_text())}
    msgs = {"odom": [], "tf": [], "tf_static": [], "points": []}
    if a.payloads:
        for kind, typ in [("odom", ODOM), ("tf", TF), ("tf_static", TF), ("points", CLOUD)]:
            for f in sorted(a.payloads.glob(f"{kind}-*.cdr")):
                msgs[kind].append(ts.deserialize_cdr(f.read_bytes(), typ))
        schemas = None
    else:
        from rosbags.highlevel import AnyReader

        schemas = {}
        with AnyReader([a.bag], default_typestore=ts) as reader:
            for c in reader.connections:
                schemas[c.topic] = (c.msgtype, c.msgdef.data if c.msgdef else None)
            for conn, _, raw in reader.messages():
                kind = conn.topic.lstrip("/")
                if kind in msgs:
                    msgs[kind].append(reader.deserialize(raw, conn.msgtype))
        topics = [("/odom", ODOM), ("/tf", TF)] + ([("/points", CLOUD)] if a.points else [])
        for topic, typ in topics:
            if schemas.get(topic, (None,))[0] != typ:
                fail(f"the bag's {topic} is {schemas.get(topic)}, not {typ}")

    rng = np.random.default_rng(1)
    checked_sampled = 0
    worst_sampled = 0.0
    seen = set()
    for m in msgs["odom"]:
        t = stamp_ns(m.header)
        s = states.get(t)
        if s is None:
            fail(f"an Odometry stamped {t} matches no state sent")
        seen.add(t)
        if (m.header.frame_id, m.child_frame_id) != (a.odom_frame, a.body_frame):
            fail(f"Odometry frames {m.header.frame_id!r} -> {m.child_frame_id!r}")
        r, v_b, pose_cov, twist_cov, sigma = expected(s)
        pp = m.pose.pose
        close(f"{t} position", [pp.position.x, pp.position.y, pp.position.z],
              s["world_from_body"]["translation"])
        o = pp.orientation
        same_rotation(f"{t} orientation", [o.x, o.y, o.z, o.w], quat(s["world_from_body"]["rotation"]))
        tw = m.twist.twist
        close(f"{t} twist.linear", [tw.linear.x, tw.linear.y, tw.linear.z], v_b)
        close(f"{t} twist.angular", [tw.angular.x, tw.angular.y, tw.angular.z],
              s["angular_velocity_body_rad_s"])
        got_pose = np.array(m.pose.covariance).reshape(6, 6)
        got_twist = np.array(m.twist.covariance).reshape(6, 6)
        if pose_cov is None:
            fail(f"{t}: a state without covariance in this test")
        close(f"{t} pose.covariance", got_pose, pose_cov)
        close(f"{t} twist.covariance", got_twist, twist_cov)
        if checked_sampled < a.sampled:
            mc_pose, mc_twist = sampled(s, sigma, rng)
            for what, got, mc in [("pose", got_pose, mc_pose), ("twist", got_twist, mc_twist)]:
                rel = np.linalg.norm(got - mc) / np.linalg.norm(got)
                worst_sampled = max(worst_sampled, rel)
                if rel > 0.03:
                    fail(f"{t} {what}.covariance is {rel:.3f} (relative) from the sampled one:\n"
                         f"{got}\nsampled\n{mc}")
            checked_sampled += 1
    if not msgs["odom"]:
        fail("no Odometry message")

    for m in msgs["tf"]:
        if len(m.transforms) != 1:
            fail(f"/tf with {len(m.transforms)} transforms, want 1")
        x = m.transforms[0]
        t = stamp_ns(x.header)
        s = states.get(t)
        if s is None:
            fail(f"a /tf transform stamped {t} matches no state sent")
        if (x.header.frame_id, x.child_frame_id) != (a.odom_frame, a.body_frame):
            fail(f"/tf frames {x.header.frame_id!r} -> {x.child_frame_id!r}")
        tr, q = x.transform.translation, x.transform.rotation
        close(f"{t} /tf translation", [tr.x, tr.y, tr.z], s["world_from_body"]["translation"])
        same_rotation(f"{t} /tf rotation", [q.x, q.y, q.z, q.w], quat(s["world_from_body"]["rotation"]))

    for m in msgs["tf_static"]:
        t = stamp_ns(m.transforms[0].header) if m.transforms else None
        s = states.get(t)
        if s is None:
            fail(f"a /tf_static message stamped {t} matches no state sent")
        if len(m.transforms) != len(s["cameras"]):
            fail(f"/tf_static with {len(m.transforms)} transforms for {len(s['cameras'])} cameras")
        for x, cam in zip(m.transforms, s["cameras"]):
            want_child = f"{a.camera_prefix}{cam['camera']}"
            if (x.header.frame_id, x.child_frame_id) != (a.body_frame, want_child):
                fail(f"/tf_static frames {x.header.frame_id!r} -> {x.child_frame_id!r}")
            tr, q = x.transform.translation, x.transform.rotation
            close(f"{t} {want_child} translation", [tr.x, tr.y, tr.z],
                  cam["body_from_camera"]["translation"])
            same_rotation(f"{t} {want_child} rotation", [q.x, q.y, q.z, q.w],
                          quat(cam["body_from_camera"]["rotation"]))

    out = {k: len(v) for k, v in msgs.items()}
    if a.points:
        out["points_matched"], out["points_left_out"] = check_clouds(
            msgs["points"], json.loads(a.points.read_text()), a.odom_frame)
    elif msgs["points"]:
        fail("PointCloud2 messages but no --points to check them against")
    out["states_matched"] = len(seen)
    out["sampled"] = checked_sampled
    out["worst_sampled_relative"] = worst_sampled
    if schemas is not None:
        out["msgdef_matches_rosbags"] = all(
            schemas[topic][1] == ts.generate_msgdef(typ, ros_version=2)[0]
            for topic, typ in topics
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
