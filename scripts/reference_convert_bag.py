#!/usr/bin/env python3
"""A straightforward bag-to-Parquet converter a user might write with rosbags + pyarrow.

The plain-Python reference of `cargo bench -p tracekit-convert --bench bags`: it does the same
job as `tracekit convert` on a ROS 1 bag in the synthetic layout (one step per third-view
frame, the nearest wrist frame, the end-effector pose interpolated at the frame time, the
gripper held, delta-pose actions) and writes one Parquet file of steps with the JPEG bytes.

    python scripts/reference_convert_bag.py [--rig] BAG OUT.parquet

`--rig`: the topics of `scripts/write_rig_recording.py` instead of the synthetic layout. BAG is
a ROS 1 bag or a ROS 2 bag folder.

Prints one JSON line: frames, seconds (from the start of the conversion), seconds_cold (from
before importing numpy, pyarrow and rosbags), input bytes, peak RSS (MiB).
"""

import time

_T_IMPORT = time.perf_counter()

import json
import resource
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from rosbags.highlevel import AnyReader

THIRD = '/camera/third_view/image/compressed'
WRIST = '/camera/wrist/image/compressed'
POSE = '/ee_pose'
GRIPPER = '/gripper/joint_states'


def stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def quat_to_rotvec(q):
    """Axis-angle of quaternions xyzw (N, 4)."""
    q = q * np.sign(q[:, 3:4] + 1e-300)
    s = np.linalg.norm(q[:, :3], axis=1)
    angle = 2 * np.arctan2(s, q[:, 3])
    with np.errstate(invalid='ignore', divide='ignore'):
        axis = np.where(s[:, None] > 1e-12, q[:, :3] / s[:, None], 0.0)
    return axis * angle[:, None]


def quat_mul(a, b):
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=1)


def main():
    global THIRD, WRIST, POSE, GRIPPER
    args = sys.argv[1:]
    if args and args[0] == '--rig':
        args.pop(0)
        THIRD = '/cam_front/color/image_raw/compressed'
        WRIST = '/cam_wrist/color/image_raw/compressed'
        POSE = '/franka/ee_pose'
        GRIPPER = '/franka/gripper/joint_states'
    bag, out = Path(args[0]), Path(args[1])
    start = time.perf_counter()
    third, wrist, poses, grip = [], [], [], []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in (THIRD, WRIST, POSE, GRIPPER)]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == THIRD:
                third.append((stamp(msg), msg.data.tobytes()))
            elif conn.topic == WRIST:
                wrist.append((stamp(msg), msg.data.tobytes()))
            elif conn.topic == POSE:
                p, q = msg.pose.position, msg.pose.orientation
                poses.append((stamp(msg), p.x, p.y, p.z, q.x, q.y, q.z, q.w))
            else:
                grip.append((stamp(msg), msg.position[0]))
    t = np.array([s for s, _ in third], dtype=np.int64)
    pose = np.array(poses, dtype=np.float64)
    pt = pose[:, 0].astype(np.int64)
    keep = (t >= pt[0]) & (t <= pt[-1])
    t = t[keep]
    images = [b for (s, b), k in zip(third, keep) if k]
    # Interpolated pose (lerp, normalised quaternion lerp), gripper held.
    pos = np.stack([np.interp(t, pt, pose[:, i]) for i in (1, 2, 3)], axis=1)
    quat = np.stack([np.interp(t, pt, pose[:, i]) for i in (4, 5, 6, 7)], axis=1)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    g = np.array(grip, dtype=np.float64)
    gi = np.clip(np.searchsorted(g[:, 0], t, side='right') - 1, 0, len(g) - 1)
    gripper = np.clip(1.0 - g[gi, 1] / 0.04, 0.0, 1.0)
    wt = np.array([s for s, _ in wrist], dtype=np.int64)
    wi = np.clip(np.searchsorted(wt, t), 0, len(wt) - 1)
    wi = np.where((wi > 0) & (np.abs(wt[wi - 1] - t) < np.abs(wt[wi] - t)), wi - 1, wi)
    wrist_images = [wrist[i][1] for i in wi]
    # Actions: position difference, rotation difference as axis-angle, next gripper.
    inv = quat * np.array([-1, -1, -1, 1.0])
    dpos = np.vstack([pos[1:] - pos[:-1], np.zeros((1, 3))])
    drot = np.vstack([quat_to_rotvec(quat_mul(quat[1:], inv[:-1])), np.zeros((1, 3))])
    gcmd = np.append(gripper[1:], gripper[-1])
    state = np.hstack([pos, quat, gripper[:, None]]).astype(np.float32)
    action = np.hstack([dpos, drot, gcmd[:, None]]).astype(np.float32)
    n = len(t)
    table = pa.table({
        'episode_index': pa.array(np.zeros(n, dtype=np.int64)),
        'frame_index': pa.array(np.arange(n, dtype=np.int64)),
        'timestamp': pa.array((t - t[0]) / 1e9),
        'time_ns': pa.array(t),
        'observation.images.third_view': pa.array(images, type=pa.binary()),
        'observation.images.wrist': pa.array(wrist_images, type=pa.binary()),
        'observation.state': pa.FixedSizeListArray.from_arrays(pa.array(state.ravel()), 8),
        'action': pa.FixedSizeListArray.from_arrays(pa.array(action.ravel()), 7),
    })
    pq.write_table(table, out)
    seconds = time.perf_counter() - start
    seconds_cold = time.perf_counter() - _T_IMPORT
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({'frames': n, 'seconds': seconds, 'seconds_cold': seconds_cold,
                      'input_bytes': sum(f.stat().st_size for f in ([bag] if bag.is_file() else bag.iterdir())),
                      'peak_rss_mib': rss_mib}))


if __name__ == '__main__':
    main()
