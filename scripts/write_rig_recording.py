#!/usr/bin/env python3
"""Write a teleop recording the way a lab's rig records it, with the plain Python libraries.

Not tracekit's own writer: ROS 2 bag folders (MCAP or sqlite3 storage, optionally split over
several files and per-message compressed) and ROS 1 bags are written by `rosbags`, bare MCAP
files by `mcap` with `rosbags` serialising the CDR payloads. The topic names are not the ones
of `tracekit synth`, so `tracekit convert` has to suggest a profile itself.

The rig: a third-view CompressedImage camera (`/cam_front/color/image_raw/compressed`), a wrist
camera at another rate (`/cam_wrist/color/image_raw/compressed`), their CameraInfo, the EE pose
(PoseStamped `/franka/ee_pose`) at 200 Hz, the gripper (JointState `/franka/gripper/joint_states`,
joint `panda_finger_joint1`) at 50 Hz and `/tf_static`; header stamps jittered, log times a
little later than the stamps. The pose and gripper are functions of time (`pose_at`, see the
tests), so any converter's output can be checked against them.

usage: write_rig_recording.py --format mcap|ros2-mcap|ros2-sqlite3|ros1 --out PATH
       --jpeg THIRD.jpg --wrist-jpeg WRIST.jpg [--seconds 6] [--third-hz 30] [--wrist-hz 15]
       [--wrist-start 0] [--wrist-gap 3,5] [--jitter-ms 2] [--split 1] [--compression message|file]
       [--chunk-kb 1024] [--bag-compression bz2|lz4] [--killed-at F]
--chunk-kb is the chunk size of bare MCAP files and of ROS 1 bags, --bag-compression the chunk
compression of ROS 1 bags. --killed-at F (sqlite3 storage) leaves the bag as a recorder killed
mid-write does: the messages after the first fraction F are only in an un-checkpointed
`NAME.db3-wal` beside the database.
JPEG files may be given several times (`--jpeg a.jpg --jpeg b.jpg`): frames cycle through them.
"""

import argparse
import math
import random
import shutil
import sys
import tempfile
from pathlib import Path

from rosbags.typesys import Stores, get_typestore

THIRD = "/cam_front/color/image_raw/compressed"
THIRD_INFO = "/cam_front/color/camera_info"
WRIST = "/cam_wrist/color/image_raw/compressed"
WRIST_INFO = "/cam_wrist/color/camera_info"
POSE = "/franka/ee_pose"
GRIPPER = "/franka/gripper/joint_states"
TF_STATIC = "/tf_static"
T0 = 1_712_000_000_000_000_000

TYPES = {
    THIRD: "sensor_msgs/msg/CompressedImage",
    WRIST: "sensor_msgs/msg/CompressedImage",
    THIRD_INFO: "sensor_msgs/msg/CameraInfo",
    WRIST_INFO: "sensor_msgs/msg/CameraInfo",
    POSE: "geometry_msgs/msg/PoseStamped",
    GRIPPER: "sensor_msgs/msg/JointState",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
}


def pose_at(t_s):
    """Position (m) and quaternion xyzw of the EE at t_s seconds from the start."""
    x = 0.4 + 0.1 * math.sin(0.5 * t_s)
    y = 0.05 * t_s
    z = 0.3 + 0.02 * math.cos(t_s)
    yaw = 0.2 * t_s
    return (x, y, z), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def finger_at(t_s, seconds):
    """Finger joint position: open (0.04) for the first half, closing over 0.5 s, then closed."""
    f = min(max((t_s - seconds / 2) / 0.5, 0.0), 1.0)
    return 0.04 * (1.0 - f)


def stamps(hz, start_s, seconds, seed, jitter_ns, gap=None):
    """Stamps at `hz`, each off by a seeded uniform offset in [-jitter_ns, jitter_ns]."""
    rng = random.Random(seed)
    out = []
    i = 0
    period = 1e9 / hz
    while True:
        nominal = start_s * 1e9 + i * period
        if nominal > seconds * 1e9:
            return out
        s = nominal * 1e-9
        if gap is None or s < gap[0] or s >= gap[1]:
            out.append(T0 + int(nominal) + int(rng.uniform(-jitter_ns, jitter_ns)))
        i += 1


class Types:
    """Message constructors of a typestore, by field name whatever the store's spelling (ROS 1
    `CameraInfo.K` is ROS 2 `k`); ROS 1's `Header.seq` is 0."""

    def __init__(self, ts):
        self.ts = ts

    def __getitem__(self, ty):
        fields = [f[0] for f in self.ts.fielddefs[ty][1]]
        cls = self.ts.types[ty]

        def make(**kw):
            lower = {k.lower(): v for k, v in kw.items()}
            return cls(**{f: kw[f] if f in kw else lower.get(f.lower(), 0) for f in fields})

        return make


def build(ts, args):
    """Every message as (log_time_ns, topic, msg), in log-time order."""
    m = Types(ts)
    Time = m["builtin_interfaces/msg/Time"]
    Header = m["std_msgs/msg/Header"]

    def header(t, frame):
        return Header(stamp=Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000), frame_id=frame)

    import numpy as np

    third_jpegs = [np.frombuffer(Path(p).read_bytes(), dtype=np.uint8) for p in args.jpeg]
    wrist_jpegs = [np.frombuffer(Path(p).read_bytes(), dtype=np.uint8) for p in args.wrist_jpeg]
    out = []
    Vector3 = m["geometry_msgs/msg/Vector3"]  # noqa: N806
    Quaternion = m["geometry_msgs/msg/Quaternion"]
    Transform = m["geometry_msgs/msg/Transform"]
    TransformStamped = m["geometry_msgs/msg/TransformStamped"]
    tf = m["tf2_msgs/msg/TFMessage"](
        transforms=[
            TransformStamped(
                header=header(T0, "panda_link0"),
                child_frame_id="cam_front_color_optical_frame",
                transform=Transform(
                    translation=Vector3(x=1.2, y=0.0, z=0.6),
                    rotation=Quaternion(x=0.0, y=-0.8, z=0.0, w=0.6),
                ),
            )
        ]
    )
    out.append((T0, TF_STATIC, tf))
    lat = 3_000_000  # the recorder logs a frame 3 ms after its stamp

    def info(t, frame, w, h):
        return m["sensor_msgs/msg/CameraInfo"](
            header=header(t, frame),
            height=h,
            width=w,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=np.array([0.9 * w, 0, w / 2, 0, 0.9 * w, h / 2, 0, 0, 1.0]),
            r=np.eye(3).reshape(9),
            p=np.array([0.9 * w, 0, w / 2, 0, 0, 0.9 * w, h / 2, 0, 0, 0, 1.0, 0]),
            binning_x=0,
            binning_y=0,
            roi=m["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )

    jitter_ns = int(args.jitter_ms * 1e6)
    gap = tuple(float(v) for v in args.wrist_gap.split(",")) if args.wrist_gap else None
    cameras = [
        (THIRD, THIRD_INFO, "cam_front_color_optical_frame", third_jpegs,
         stamps(args.third_hz, 0.0, args.seconds, 1, jitter_ns)),
        (WRIST, WRIST_INFO, "cam_wrist_color_optical_frame", wrist_jpegs,
         stamps(args.wrist_hz, args.wrist_start, args.seconds, 2, jitter_ns, gap)),
    ]
    for topic, info_topic, frame, jpegs, times in cameras:
        for i, t in enumerate(times):
            img = m["sensor_msgs/msg/CompressedImage"](
                header=header(t, frame), format="jpeg", data=jpegs[i % len(jpegs)]
            )
            out.append((t + lat, topic, img))
            out.append((t + lat, info_topic, info(t, frame, args.width, args.height)))
    # The pose and gripper streams run a little past the cameras, as a robot driver does.
    Pose = m["geometry_msgs/msg/Pose"]
    Point = m["geometry_msgs/msg/Point"]
    for t in stamps(args.pose_hz, -0.05, args.seconds + 0.05, 3, jitter_ns // 4):
        (x, y, z), (qx, qy, qz, qw) = pose_at((t - T0) * 1e-9)
        msg = m["geometry_msgs/msg/PoseStamped"](
            header=header(t, "panda_link0"),
            pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
        )
        out.append((t + 500_000, POSE, msg))
    for t in stamps(args.gripper_hz, -0.05, args.seconds + 0.05, 4, jitter_ns // 4):
        q = finger_at((t - T0) * 1e-9, args.seconds)
        msg = m["sensor_msgs/msg/JointState"](
            header=header(t, ""),
            name=["panda_finger_joint1", "panda_finger_joint2"],
            position=np.array([q, q]),
            velocity=np.zeros(2),
            effort=np.zeros(2),
        )
        out.append((t + 1_000_000, GRIPPER, msg))
    out.sort(key=lambda r: r[0])
    return out


def write_rosbag2(path, messages, ts, storage, compression):
    from rosbags.rosbag2 import StoragePlugin, Writer

    from rosbags.rosbag2.writer import CompressionFormat, CompressionMode

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(path, version=8, storage_plugin=plugin)
    if compression:
        mode = CompressionMode.MESSAGE if compression == "message" else CompressionMode.FILE
        writer.set_compression(mode, CompressionFormat.ZSTD)
    writer.open()
    conns = {}
    for topic, ty in TYPES.items():
        conns[topic] = writer.add_connection(topic, ty, typestore=ts)
    for log_time, topic, msg in messages:
        writer.write(conns[topic], log_time, ts.serialize_cdr(msg, TYPES[topic]))
    writer.close()


def write_split_rosbag2(path, messages, ts, storage, parts, compression):
    """rosbags writes one file per bag: write `parts` bags over consecutive time ranges and
    join them into one folder whose metadata.yaml lists the files in order, as a recorder with
    `--max-bag-duration` leaves them."""
    from ruamel.yaml import YAML

    yaml = YAML()
    path = Path(path)
    tmp = Path(tempfile.mkdtemp(dir=path.parent))
    n = len(messages)
    metas = []
    files = []
    for p in range(parts):
        chunk = messages[p * n // parts : (p + 1) * n // parts]
        sub = tmp / f"part{p}"
        write_rosbag2(sub, chunk, ts, storage, compression)
        meta = yaml.load((sub / "metadata.yaml").read_text())
        info = meta["rosbag2_bagfile_information"]
        (name,) = info["relative_file_paths"]
        new_name = f"{path.name}_{p}" + "".join(Path(name).suffixes)
        files.append((sub / name, new_name))
        info["files"][0]["path"] = new_name
        metas.append(info)
    path.mkdir()
    for src, name in files:
        shutil.move(str(src), str(path / name))
    joined = metas[0]
    joined["relative_file_paths"] = [name for _, name in files]
    joined["files"] = [m["files"][0] for m in metas]
    joined["message_count"] = sum(m["message_count"] for m in metas)
    start = metas[0]["starting_time"]["nanoseconds_since_epoch"]
    last = metas[-1]
    end = last["starting_time"]["nanoseconds_since_epoch"] + last["duration"]["nanoseconds"]
    joined["duration"]["nanoseconds"] = end - start
    for topic in joined["topics_with_message_count"]:
        name = topic["topic_metadata"]["name"]
        topic["message_count"] = sum(
            t["message_count"]
            for m in metas
            for t in m["topics_with_message_count"]
            if t["topic_metadata"]["name"] == name
        )
    with open(path / "metadata.yaml", "w") as f:
        yaml.dump({"rosbag2_bagfile_information": joined}, f)
    shutil.rmtree(tmp)


def ros1_typestore():
    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def write_ros1(path, messages, ts, chunk_kb, compression):
    from rosbags.rosbag1 import Writer

    writer = Writer(path)
    writer.chunk_threshold = chunk_kb * 1024
    if compression:
        writer.set_compression(Writer.CompressionFormat[compression.upper()])
    writer.open()
    conns = {}
    for topic, ty in TYPES.items():
        conns[topic] = writer.add_connection(topic, ty, typestore=ts)
    for log_time, topic, msg in messages:
        writer.write(conns[topic], log_time, ts.serialize_ros1(msg, TYPES[topic]))
    writer.close()


def kill_sqlite3(path, fraction):
    """Rewrite the sqlite3 bag at `path` as a killed recorder leaves it: the messages after the
    first `fraction` are committed to the write-ahead log and never checkpointed."""
    import subprocess

    db = next(Path(path).glob("*.db3"))
    code = f"""
import os, sqlite3
con = sqlite3.connect({str(db)!r})
rows = con.execute('SELECT id, topic_id, timestamp, data FROM messages ORDER BY id').fetchall()
keep = max(int(len(rows) * {fraction!r}), 1)
con.execute('DELETE FROM messages WHERE id > ?', (rows[keep - 1][0],))
con.commit()
con.execute('VACUUM')
con.execute('PRAGMA journal_mode=WAL')
con.execute('PRAGMA wal_autocheckpoint=0')
con.executemany('INSERT INTO messages (id, topic_id, timestamp, data) VALUES (?, ?, ?, ?)', rows[keep:])
con.commit()
os._exit(0)  # no close, so no checkpoint: the log stays
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def write_mcap(path, messages, ts, chunk_kb):
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=chunk_kb * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="write_rig_recording.py")
        channels = {}
        for topic, ty in TYPES.items():
            text, _ = ts.generate_msgdef(ty, ros_version=2)
            schema = writer.register_schema(name=ty, encoding="ros2msg", data=text.encode())
            channels[topic] = writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema)
        for seq, (log_time, topic, msg) in enumerate(messages):
            writer.add_message(
                channel_id=channels[topic],
                log_time=log_time,
                publish_time=log_time,
                sequence=seq,
                data=bytes(ts.serialize_cdr(msg, TYPES[topic])),
            )
        writer.finish()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--format", required=True, choices=["mcap", "ros2-mcap", "ros2-sqlite3", "ros1"])
    ap.add_argument("--out", required=True)
    ap.add_argument("--jpeg", action="append", required=True)
    ap.add_argument("--wrist-jpeg", action="append", required=True)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--third-hz", type=float, default=30.0)
    ap.add_argument("--wrist-hz", type=float, default=15.0)
    ap.add_argument("--wrist-start", type=float, default=0.0)
    ap.add_argument("--wrist-gap", default="")
    ap.add_argument("--pose-hz", type=float, default=200.0)
    ap.add_argument("--gripper-hz", type=float, default=50.0)
    ap.add_argument("--jitter-ms", type=float, default=2.0)
    ap.add_argument("--split", type=int, default=1)
    ap.add_argument("--compression", choices=["message", "file"], help="rosbag2 zstd compression")
    ap.add_argument("--chunk-kb", type=int, default=1024, help="chunk size (bare MCAP, ROS 1)")
    ap.add_argument("--bag-compression", choices=["bz2", "lz4"], help="ROS 1 chunk compression")
    ap.add_argument("--killed-at", type=float, help="sqlite3: messages after this fraction only in the WAL")
    args = ap.parse_args()
    ts = ros1_typestore() if args.format == "ros1" else get_typestore(Stores.ROS2_HUMBLE)
    messages = build(ts, args)
    if args.format == "mcap":
        write_mcap(args.out, messages, ts, args.chunk_kb)
    elif args.format == "ros1":
        write_ros1(args.out, messages, ts, args.chunk_kb, args.bag_compression)
    else:
        storage = args.format.split("-")[1]
        if args.split > 1:
            write_split_rosbag2(args.out, messages, ts, storage, args.split, args.compression)
        else:
            write_rosbag2(args.out, messages, ts, storage, args.compression)
        if args.killed_at is not None:
            kill_sqlite3(args.out, args.killed_at)
    print(len(messages))


if __name__ == "__main__":
    sys.exit(main())
