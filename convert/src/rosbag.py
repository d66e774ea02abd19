"""The Python side of tracekit's ROS bag reader and writer (embedded through pyo3).

Rust calls `open_bag(path)` and then `Bag.topics()` / `Bag.next_batch(n)`. Every decoded message
crosses as a flat tuple of Python scalars, lists and `bytes` (image payloads and numeric arrays via
`.tobytes()`: no per-pixel Python work, no alignment requirements on the Rust side).

Message tuples, by kind (the first element of each row):
  ("image",            topic, log_ns, stamp_ns, frame_id, height, width, encoding, is_bigendian, step, data)
  ("compressed_image", topic, log_ns, stamp_ns, frame_id, format, data)
  ("camera_info",      topic, log_ns, stamp_ns, frame_id, height, width, distortion_model, d, k, r, p)
  ("joint_state",      topic, log_ns, stamp_ns, frame_id, names, position_f64le, velocity_f64le, effort_f64le)
  ("pose_stamped",     topic, log_ns, stamp_ns, frame_id, px, py, pz, qx, qy, qz, qw)
  ("tf",               topic, log_ns, [(stamp_ns, parent, child, tx, ty, tz, qx, qy, qz, qw), ...])
  ("transform_stamped", topic, log_ns, (stamp_ns, parent, child, tx, ty, tz, qx, qy, qz, qw))
  ("error",            topic, log_ns, msgtype, reason)   a payload that does not decode
  ("string",           topic, log_ns, data)
  ("raw",              topic, log_ns, msgtype, payload)  serialised as the standard definition
                                                         says: decoded on the Rust side

A connection whose definition is the standard one (ROS 1: the bag's MD5 equals the built-in
definition's; ROS 2: a built-in type) crosses as "raw" serialised bytes, which the Rust CDR /
ROS 1 decoder reads: no Python deserialisation at all. Other connections (old bags with their
own definitions) are deserialised here with the definition that works.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore, get_types_from_idl, get_types_from_msg

# ROS 2 names of the message types the converter understands, and the kind each decodes to.
KINDS = {
    'sensor_msgs/msg/Image': 'image',
    'sensor_msgs/msg/CompressedImage': 'compressed_image',
    'sensor_msgs/msg/CameraInfo': 'camera_info',
    'sensor_msgs/msg/JointState': 'joint_state',
    'geometry_msgs/msg/PoseStamped': 'pose_stamped',
    'geometry_msgs/msg/TransformStamped': 'transform_stamped',
    'tf2_msgs/msg/TFMessage': 'tf',
    'tf/msg/tfMessage': 'tf',
    'std_msgs/msg/String': 'string',
}

# tf2_msgs/TFMessage is not in rosbags' ROS 1 (noetic) store; bags carry it, the writer registers it.
TF2_MSGS_TFMESSAGE = 'geometry_msgs/TransformStamped[] transforms\n'


def normalize_type(name: str) -> str:
    """`pkg/Type` (ROS 1, old rosbag2 metadata) -> `pkg/msg/Type`."""
    parts = name.split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    return name


def stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def as_bytes(array) -> bytes:
    if isinstance(array, (bytes, bytearray, memoryview)):
        return bytes(array)
    return np.ascontiguousarray(array).tobytes()


def f64_bytes(array) -> bytes:
    return np.asarray(array, dtype='<f8').tobytes()


def transform_tuple(t):
    tr = t.transform.translation
    q = t.transform.rotation
    return (stamp_ns(t.header.stamp), t.header.frame_id, t.child_frame_id, float(tr.x), float(tr.y),
            float(tr.z), float(q.x), float(q.y), float(q.z), float(q.w))


def to_row(kind: str, topic: str, log_ns: int, msg):
    if kind == 'image':
        h = msg.header
        return (kind, topic, log_ns, stamp_ns(h.stamp), h.frame_id, int(msg.height), int(msg.width),
                msg.encoding, int(msg.is_bigendian), int(msg.step), as_bytes(msg.data))
    if kind == 'compressed_image':
        h = msg.header
        return (kind, topic, log_ns, stamp_ns(h.stamp), h.frame_id, msg.format, as_bytes(msg.data))
    if kind == 'camera_info':
        h = msg.header
        # ROS 1 spells the matrices D K R P, ROS 2 d k r p.
        def mat(name):
            value = getattr(msg, name, None)
            if value is None:
                value = getattr(msg, name.upper())
            return [float(x) for x in value]
        return (kind, topic, log_ns, stamp_ns(h.stamp), h.frame_id, int(msg.height), int(msg.width),
                msg.distortion_model, mat('d'), mat('k'), mat('r'), mat('p'))
    if kind == 'joint_state':
        h = msg.header
        return (kind, topic, log_ns, stamp_ns(h.stamp), h.frame_id, list(msg.name),
                f64_bytes(msg.position), f64_bytes(msg.velocity), f64_bytes(msg.effort))
    if kind == 'pose_stamped':
        h = msg.header
        p = msg.pose.position
        q = msg.pose.orientation
        return (kind, topic, log_ns, stamp_ns(h.stamp), h.frame_id, float(p.x), float(p.y), float(p.z),
                float(q.x), float(q.y), float(q.z), float(q.w))
    if kind == 'tf':
        return (kind, topic, log_ns, [transform_tuple(t) for t in msg.transforms])
    if kind == 'transform_stamped':
        return (kind, topic, log_ns, transform_tuple(msg))
    if kind == 'string':
        return (kind, topic, log_ns, msg.data)
    raise ValueError(f'unknown kind {kind}')


class Decoder:
    """Deserialises one connection's payloads with the first type definition that works."""

    def __init__(self, typestore, typename: str, ros1: bool, standard: bool = False):
        self.msgdef = typestore.get_msgdef(typename)
        self.ts = typestore
        self.typename = typename
        self.ros1 = ros1
        self.trailing = 0
        # The standard layout: payloads go to Rust as they are.
        self.standard = standard

    def __call__(self, raw):
        md = self.msgdef
        if self.ros1:
            # Called below the typestore's size check: some recorders (the RealSense SDK) append
            # bytes after the standard layout; the message itself is intact, so decode it anyway.
            msg, pos = md.deserialize_ros1(raw, 0, md.cls, self.ts)
            if pos != len(raw):
                if pos > len(raw):
                    raise ValueError(f'message ends after the payload ({pos} > {len(raw)} bytes)')
                self.trailing += 1
            return msg
        return self.ts.deserialize_cdr(raw, self.typename)


class Bag:
    def __init__(self, path: str):
        self.path = Path(path)
        p = self.path
        if p.is_file() and p.suffix == '.bag':
            from rosbags.rosbag1 import Reader
            self.ros1 = True
        elif p.is_dir() or p.suffix in ('.db3', '.mcap'):
            from rosbags.rosbag2 import Reader
            self.ros1 = False
        else:
            raise ValueError(f'not a ROS bag (expected a .bag file, a rosbag2 folder with metadata.yaml, or a .db3/.mcap file)')
        self.reader = Reader(p)
        self.reader.open()
        self.base = _ros1_store() if self.ros1 else get_typestore(Stores.LATEST)
        self.decoders = {}  # connection id -> Decoder | str (reason it cannot decode)
        self.iterator = None
        self.decoded = 0
        self.failed = {}  # topic -> (count, first error)

    def close(self):
        self.reader.close()

    def _store_from_bag(self, conn, typename):
        data = conn.msgdef.data if conn.msgdef else ''
        if not data:
            raise ValueError('the bag carries no message definition for it')
        if conn.msgdef.format.name == 'IDL':
            types = get_types_from_idl(data)
        else:
            types = get_types_from_msg(data, typename)
        store = get_typestore(Stores.EMPTY)
        store.register(types)
        store.get_msgdef(typename)  # generates the (de)serialisers; raises on missing dependencies
        return store

    def _decoder(self, conn):
        key = (conn.topic, normalize_type(conn.msgtype))
        if key in self.decoders:
            return self.decoders[key]
        typename = key[1]
        errors = []
        candidates = []
        if typename in self.base.fielddefs:
            digest_ok = True
            if self.ros1 and conn.digest:
                try:
                    _, md5 = self.base.generate_msgdef(typename, ros_version=1)
                    digest_ok = md5 == conn.digest
                except Exception:  # noqa: BLE001
                    digest_ok = False
            candidates.append(('store', digest_ok))
        candidates.append(('bag', True))
        # Prefer the built-in definition when its checksum matches the bag's, then the bag's
        # own definitions, then the built-in one regardless (old `roslib/Header` style bags).
        order = [c for c in candidates if c == ('store', True)] + [('bag', True)] + \
                [c for c in candidates if c == ('store', False)]
        dec = None
        for source, digest_ok in order:
            try:
                store = self.base if source == 'store' else self._store_from_bag(conn, typename)
                dec = Decoder(store, typename, self.ros1, standard=source == 'store' and digest_ok)
                break
            except Exception as exc:  # noqa: BLE001
                errors.append(f'{source} definition: {exc}')
        if dec is None:
            dec = 'cannot parse its message definition (' + '; '.join(errors) + ')'
        self.decoders[key] = dec
        return dec

    def _parse_note(self, conn, typename):
        data = conn.msgdef.data if conn.msgdef else ''
        if not data:
            return 'not a message type the converter reads (no definition in the bag)'
        try:
            if conn.msgdef.format.name == 'IDL':
                get_types_from_idl(data)
            else:
                get_types_from_msg(data, typename)
        except Exception as exc:  # noqa: BLE001
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            return f'cannot parse its message definition ({first[:120]})'
        return 'not a message type the converter reads'

    def topics(self):
        """[(topic, msgtype, encoding, count, kind or '', note, first_ns, last_ns)] in first-seen
        order, merged over the connections of a topic; times are None where the bag has no index."""
        out = {}
        for conn in self.reader.connections:
            typename = normalize_type(conn.msgtype)
            kind = KINDS.get(typename, '')
            note = ''
            if kind:
                dec = self._decoder(conn)
                if isinstance(dec, str):
                    note = dec
                    kind = ''
            elif typename in self.base.fielddefs:
                note = 'not a message type the converter reads'
            else:
                note = self._parse_note(conn, typename)
            encoding = 'ros1' if self.ros1 else getattr(conn.ext, 'serialization_format', 'cdr')
            entry = out.setdefault(conn.topic, [conn.topic, typename, encoding, 0, kind, note, None, None])
            entry[3] += conn.msgcount
            index = getattr(self.reader, 'indexes', {}).get(conn.id) if self.ros1 else None
            if index:
                first, last = index[0].time, index[-1].time
                entry[6] = first if entry[6] is None else min(entry[6], first)
                entry[7] = last if entry[7] is None else max(entry[7], last)
        if not self.ros1:
            # metadata.yaml has no per-topic times: give each topic the bag's range, so the
            # recording's duration is right and a topic's rate is its average over the bag.
            start = getattr(self.reader, 'start_time', None)
            end = getattr(self.reader, 'end_time', None)
            if start is not None and end is not None and end >= start:
                for entry in out.values():
                    if entry[3] > 0 and entry[6] is None:
                        entry[6], entry[7] = int(start), int(end)
        return [tuple(v) for v in out.values()]

    def message_count(self):
        return int(self.reader.message_count)

    def start(self, topics):
        wanted = set(topics) if topics is not None else None
        conns = []
        for conn in self.reader.connections:
            if wanted is not None and conn.topic not in wanted:
                continue
            kind = KINDS.get(normalize_type(conn.msgtype))
            if kind and not isinstance(self._decoder(conn), str):
                conns.append(conn)
        self.iterator = self._raw_messages(conns) if conns else iter(())

    def _raw_messages(self, conns):
        storage = getattr(self.reader, 'storage', None)
        if self.ros1 or not hasattr(storage, 'storages'):
            yield from self.reader.messages(connections=conns)
            return
        # rosbag2 folders: rosbags matches the metadata.yaml connections against each storage
        # file's by QoS too, and real recorders write different QoS spellings in the two places
        # (the rosbag2 talker bags: deadline 0 vs. INT_MAX), which silently yields no messages.
        # Match on topic and type only, file by file (split bags are in time order).
        keys = {(c.topic, normalize_type(c.msgtype)) for c in conns}
        per_message = self.reader.compression_mode == 'message'
        if per_message:
            from rosbags.rosbag2.reader import zstd
        for part in storage.storages:
            sconns = [x for x in part.connections if (x.topic, normalize_type(x.msgtype)) in keys]
            if not sconns:
                continue
            for sconn, log_ns, data in part.messages(sconns, None, None):
                yield sconn, log_ns, zstd.decompress(data) if per_message else data

    def next_batch(self, n: int, max_bytes: int = 32 << 20):
        """Up to `n` rows (fewer once `max_bytes` of payload are in); [] at the end."""
        rows = []
        size = 0
        for conn, log_ns, raw in self.iterator:
            typename = normalize_type(conn.msgtype)
            dec = self.decoders[(conn.topic, typename)]
            if dec.standard:
                rows.append(('raw', conn.topic, int(log_ns), typename,
                             raw if isinstance(raw, bytes) else bytes(raw)))
                size += len(raw)
                if len(rows) >= n or size >= max_bytes:
                    break
                continue
            try:
                rows.append(to_row(KINDS[typename], conn.topic, int(log_ns), dec(raw)))
                self.decoded += 1
            except Exception as exc:  # noqa: BLE001
                count, first = self.failed.get(conn.topic, (0, f'at {log_ns} ns: {exc}'))
                self.failed[conn.topic] = (count + 1, first)
                rows.append(('error', conn.topic, int(log_ns), typename, f'{type(exc).__name__}: {exc}'))
            size += len(raw)
            if len(rows) >= n or size >= max_bytes:
                break
        return rows

    def stats(self):
        """(decoded, [(topic, failed, first error)], [(topic, messages with trailing bytes)])."""
        trailing = {}
        for (topic, _), dec in self.decoders.items():
            if isinstance(dec, Decoder) and dec.trailing:
                trailing[topic] = trailing.get(topic, 0) + dec.trailing
        return (self.decoded, [(t, c, e) for t, (c, e) in self.failed.items()], list(trailing.items()))


def open_bag(path: str) -> Bag:
    return Bag(path)


# --- writing ROS 1 bags -----------------------------------------------------------------------

def _ros1_store():
    store = get_typestore(Stores.ROS1_NOETIC)
    if 'tf2_msgs/msg/TFMessage' not in store.fielddefs:
        store.register(get_types_from_msg(TF2_MSGS_TFMESSAGE, 'tf2_msgs/msg/TFMessage'))
    return store


def write_ros1_bag(path: str, rows, compression: str = '') -> int:
    """Write rows (the tuples above, `kind, topic, log_ns, ...`) to a new ROS 1 bag at `path`.

    Writes to `path + '.partial'` and renames, so no half-written bag is left behind.
    """
    from rosbags.rosbag1 import Writer

    store = _ros1_store()
    T = store.types
    Time = T['builtin_interfaces/msg/Time']
    Header = T['std_msgs/msg/Header']

    def header(stamp, frame_id, seq=0):
        return Header(seq=seq, stamp=Time(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000),
                      frame_id=frame_id)

    def transform(t):
        s, parent, child, tx, ty, tz, qx, qy, qz, qw = t
        G = 'geometry_msgs/msg/'
        return T[G + 'TransformStamped'](
            header=header(s, parent), child_frame_id=child,
            transform=T[G + 'Transform'](translation=T[G + 'Vector3'](x=tx, y=ty, z=tz),
                                         rotation=T[G + 'Quaternion'](x=qx, y=qy, z=qz, w=qw)))

    typenames = {
        'image': 'sensor_msgs/msg/Image',
        'compressed_image': 'sensor_msgs/msg/CompressedImage',
        'camera_info': 'sensor_msgs/msg/CameraInfo',
        'joint_state': 'sensor_msgs/msg/JointState',
        'pose_stamped': 'geometry_msgs/msg/PoseStamped',
        'tf': 'tf2_msgs/msg/TFMessage',
        'transform_stamped': 'geometry_msgs/msg/TransformStamped',
        'string': 'std_msgs/msg/String',
    }

    def build(row):
        kind = row[0]
        if kind == 'image':
            _, _, _, s, fid, h, w, enc, be, step, data = row
            return T['sensor_msgs/msg/Image'](header=header(s, fid), height=h, width=w, encoding=enc,
                                              is_bigendian=be, step=step,
                                              data=np.frombuffer(data, dtype=np.uint8))
        if kind == 'compressed_image':
            _, _, _, s, fid, fmt, data = row
            return T['sensor_msgs/msg/CompressedImage'](header=header(s, fid), format=fmt,
                                                        data=np.frombuffer(data, dtype=np.uint8))
        if kind == 'camera_info':
            _, _, _, s, fid, h, w, model, d, k, r, p = row
            RoI = T['sensor_msgs/msg/RegionOfInterest']
            return T['sensor_msgs/msg/CameraInfo'](
                header=header(s, fid), height=h, width=w, distortion_model=model,
                D=np.array(d, dtype=np.float64), K=np.array(k, dtype=np.float64),
                R=np.array(r, dtype=np.float64), P=np.array(p, dtype=np.float64),
                binning_x=0, binning_y=0,
                roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        if kind == 'joint_state':
            _, _, _, s, fid, names, pos, vel, eff = row
            return T['sensor_msgs/msg/JointState'](
                header=header(s, fid), name=list(names),
                position=np.frombuffer(pos, dtype='<f8').copy(),
                velocity=np.frombuffer(vel, dtype='<f8').copy(),
                effort=np.frombuffer(eff, dtype='<f8').copy())
        if kind == 'pose_stamped':
            _, _, _, s, fid, px, py, pz, qx, qy, qz, qw = row
            G = 'geometry_msgs/msg/'
            return T[G + 'PoseStamped'](header=header(s, fid), pose=T[G + 'Pose'](
                position=T[G + 'Point'](x=px, y=py, z=pz),
                orientation=T[G + 'Quaternion'](x=qx, y=qy, z=qz, w=qw)))
        if kind == 'tf':
            return T['tf2_msgs/msg/TFMessage'](transforms=[transform(t) for t in row[3]])
        if kind == 'transform_stamped':
            return transform(row[3])
        if kind == 'string':
            return T['std_msgs/msg/String'](data=row[3])
        raise ValueError(f'unknown message kind {kind!r}')

    final = Path(path)
    tmp = final.with_name(final.name + '.partial')
    if tmp.exists():
        tmp.unlink()
    written = 0
    try:
        writer = Writer(tmp)
        if compression:
            writer.set_compression(Writer.CompressionFormat[compression.upper()])
        with writer:
            conns = {}
            for row in rows:
                kind, topic, log_ns = row[0], row[1], row[2]
                typename = typenames[kind]
                conn = conns.get(topic)
                if conn is None:
                    conn = writer.add_connection(topic, typename, typestore=store)
                    conns[topic] = conn
                elif conn.msgtype != typename:
                    raise ValueError(f'topic {topic} carries both {conn.msgtype} and {typename}')
                writer.write(conn, int(log_ns), store.serialize_ros1(build(row), typename))
                written += 1
        os.replace(tmp, final)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    return written
