#!/usr/bin/env python3
"""A straightforward MCAP -> Parquet teleop converter, as a user might write it in Python.

The reference the `convert` benchmark compares against: the same job as `tracekit convert`
on the synthetic layout (third-view + wrist CompressedImage, PoseStamped at 100 Hz, gripper
JointState, task String), with `mcap` for the container, `rosbags` for CDR deserialisation,
numpy for alignment (nearest frame, lerp + slerp), delta-pose actions, the no-op filter, and
`pyarrow` to write one Parquet file of steps per run. Single process, like most such scripts.

usage: reference_convert_mcap.py [--rig] OUT_DIR RECORDING.mcap|BAG_FOLDER...
`--rig`: the topics of `scripts/write_rig_recording.py` instead of the synthetic layout. A ROS 2
bag folder is read through the `.mcap` files in it. Each wrist frame is matched within one of
its own periods, as tracekit does, so a wrist at half the third view's rate drops no step.
prints one JSON line: {"files", "frames", "steps", "bytes_in", "seconds", "peak_rss_kb"}
"""

import json
import os
import resource
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

THIRD = "/camera/third_view/image/compressed"
WRIST = "/camera/wrist/image/compressed"
POSE = "/ee_pose"
GRIPPER = "/gripper/joint_states"
TASK = "/task"
JOINT = "gripper_finger_joint"
OPEN, CLOSED = 0.04, 0.0

RIG = {
    "THIRD": "/cam_front/color/image_raw/compressed",
    "WRIST": "/cam_wrist/color/image_raw/compressed",
    "POSE": "/franka/ee_pose",
    "GRIPPER": "/franka/gripper/joint_states",
    "TASK": "/task",
    "JOINT": "panda_finger_joint1",
}

typestore = get_typestore(Stores.ROS2_HUMBLE)


def stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def quat_mul(a, b):
    x1, y1, z1, w1 = a
    x2, y2, z2, w2 = b
    return np.array([
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ])


def slerp(q0, q1, f):
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + f * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - f) * th) * q0 + np.sin(f * th) * q1) / np.sin(th)


def axis_angle(q):
    q = q if q[3] >= 0 else -q
    s = np.linalg.norm(q[:3])
    if s < 1e-12:
        return 2.0 * q[:3]
    return q[:3] / s * 2.0 * np.arctan2(s, q[3])


def storage_files(path):
    """A bag folder's uncompressed .mcap files in name order (fewer than ten splits), or the file."""
    if os.path.isdir(path):
        return sorted(os.path.join(path, n) for n in os.listdir(path) if n.endswith(".mcap"))
    return [path]


def messages(path):
    for file in storage_files(path):
        with open(file, "rb") as f:
            reader = make_reader(f)
            yield from reader.iter_messages(topics=[THIRD, WRIST, POSE, GRIPPER, TASK])


def convert_file(path):
    third, wrist, poses, grip, task = [], [], [], [], ""
    for schema, channel, message in messages(path):
        msg = typestore.deserialize_cdr(message.data, schema.name)
        t = channel.topic
        if t == THIRD:
            third.append((stamp(msg), bytes(msg.data)))
        elif t == WRIST:
            wrist.append((stamp(msg), bytes(msg.data)))
        elif t == POSE:
            p, o = msg.pose.position, msg.pose.orientation
            poses.append((stamp(msg), p.x, p.y, p.z, o.x, o.y, o.z, o.w))
        elif t == GRIPPER:
            i = list(msg.name).index(JOINT)
            grip.append((stamp(msg), (msg.position[i] - OPEN) / (CLOSED - OPEN)))
        elif t == TASK:
            task = msg.data
    third.sort(key=lambda x: x[0])
    wrist.sort(key=lambda x: x[0])
    P = np.array(sorted(poses))
    G = np.array(sorted(grip))
    wt = np.array([w[0] for w in wrist])
    period = np.median(np.diff(wt))
    rows = []
    for t, img in third:
        if t < P[0, 0] or t > P[-1, 0] or t < G[0, 0]:
            continue
        j = int(np.argmin(np.abs(wt - t)))
        if abs(wt[j] - t) > period:
            continue
        i = int(np.searchsorted(P[:, 0], t))
        if P[i, 0] == t:
            pos, q = P[i, 1:4], P[i, 4:8]
        else:
            a, b = P[i - 1], P[i]
            f = (t - a[0]) / (b[0] - a[0])
            pos = a[1:4] + f * (b[1:4] - a[1:4])
            q = slerp(a[4:8], b[4:8], f)
        g = float(np.clip(np.interp(t, G[:, 0], G[:, 1]), 0, 1))
        rows.append((t, img, wrist[j][1], pos, q, g))
    # actions and the no-op filter
    n = len(rows)
    acts = []
    for k in range(n):
        if k + 1 < n:
            _, _, _, p0, q0, _ = rows[k]
            _, _, _, p1, q1, g1 = rows[k + 1]
            dq = quat_mul(q1, q0 * np.array([-1, -1, -1, 1]))
            acts.append(np.concatenate([p1 - p0, axis_angle(dq), [g1]]))
        else:
            acts.append(np.array([0, 0, 0, 0, 0, 0, rows[k][5]]))
    keep, last = [], None
    for k, a in enumerate(acts):
        noop = k + 1 < n and np.linalg.norm(a[:6]) < 1e-4 and last is not None and abs(a[6] - last) <= 0.01
        if not noop:
            keep.append(k)
            last = a[6]
    aligned = len(rows)
    rows = [rows[k] for k in keep]
    acts = []
    for k in range(len(rows)):
        if k + 1 < len(rows):
            _, _, _, p0, q0, _ = rows[k]
            _, _, _, p1, q1, g1 = rows[k + 1]
            dq = quat_mul(q1, q0 * np.array([-1, -1, -1, 1]))
            acts.append(np.concatenate([p1 - p0, axis_angle(dq), [g1]]))
        else:
            acts.append(np.array([0, 0, 0, 0, 0, 0, rows[k][5]]))
    return task, rows, acts, aligned


def main():
    args = sys.argv[1:]
    if args and args[0] == "--rig":
        args.pop(0)
        globals().update(RIG)
    out, inputs = args[0], args[1:]
    os.makedirs(out, exist_ok=True)
    start = time.perf_counter()
    frames = steps = 0
    cols = {k: [] for k in ["episode_index", "frame_index", "timestamp", "time_ns", "third", "wrist", "state", "action", "task"]}
    for e, path in enumerate(inputs):
        task, rows, acts, aligned = convert_file(path)
        frames += aligned
        t0 = rows[0][0] if rows else 0
        for k, ((t, a_img, b_img, pos, q, g), act) in enumerate(zip(rows, acts)):
            cols["episode_index"].append(e)
            cols["frame_index"].append(k)
            cols["timestamp"].append((t - t0) * 1e-9)
            cols["time_ns"].append(t)
            cols["third"].append({"bytes": a_img, "path": None})
            cols["wrist"].append({"bytes": b_img, "path": None})
            cols["state"].append([float(v) for v in [*pos, *q, g]])
            cols["action"].append([float(v) for v in act])
            cols["task"].append(task)
            steps += 1
    img = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    table = pa.table({
        "episode_index": pa.array(cols["episode_index"], pa.int64()),
        "frame_index": pa.array(cols["frame_index"], pa.int64()),
        "timestamp": pa.array(cols["timestamp"], pa.float64()),
        "time_ns": pa.array(cols["time_ns"], pa.int64()),
        "observation.images.third_view": pa.array(cols["third"], img),
        "observation.images.wrist": pa.array(cols["wrist"], img),
        "observation.state": pa.array(cols["state"], pa.list_(pa.float32(), 8)),
        "action": pa.array(cols["action"], pa.list_(pa.float32(), 7)),
        "task": pa.array(cols["task"], pa.string()),
    })
    pq.write_table(table, os.path.join(out, "steps.parquet"), compression="zstd")
    seconds = time.perf_counter() - start
    print(json.dumps({
        "files": len(inputs),
        "frames": frames,
        "steps": steps,
        "bytes_in": sum(os.path.getsize(f) for p in inputs for f in storage_files(p)),
        "seconds": seconds,
        "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
    }))


if __name__ == "__main__":
    main()
