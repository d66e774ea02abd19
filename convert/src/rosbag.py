"""The Python side of tracekit's ROS bag reader and writer (embedded through pyo3).

Rust calls `open_bag(path, salvage)` and then `Bag.topics()` / `Bag.next_batch(n)`. Every decoded message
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
import shutil
import struct
import sys
import tempfile
from pathlib import Path

# numpy is imported only where a payload is deserialised in Python (not on the standard path,
# which hands raw bytes to Rust); its BLAS threads would only compete with tracekit's own.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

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

# The connections whose payloads cross to Rust as they are (`raw` rows): these types in their
# standard layout. ROS 2: the built-in definitions (every rosbag2 bag of the type uses them);
# ROS 1: the MD5 sums of the noetic definitions, which a connection's `md5sum` must equal.
# Kept here so that opening a bag of standard types needs no typestore (loading one takes
# 0.4-0.6 s); `standard_mismatches` checks them against rosbags' stores.
STANDARD_ROS2 = frozenset(t for t in KINDS if t != 'tf/msg/tfMessage')
STANDARD_ROS1_MD5 = {
    'sensor_msgs/msg/Image': '060021388200f6f0f447d0fcd9c64743',
    'sensor_msgs/msg/CompressedImage': '8f7a12909da2c9d3332d540a0977563f',
    'sensor_msgs/msg/CameraInfo': 'c9a58c1b0b154e0e6da7578cb991d214',
    'sensor_msgs/msg/JointState': '3066dcd76a6cfaef579bd0f34173e9fd',
    'geometry_msgs/msg/PoseStamped': 'd3812c3cbc69362b77dc0b19b345f8f5',
    'geometry_msgs/msg/TransformStamped': 'b5764a33bfeb3588febc2682852579b0',
    'tf2_msgs/msg/TFMessage': '94810edda583a504dfda3829e70d7eec',
    # ROS 1's tf/tfMessage has tf2_msgs/TFMessage's definition, hence its MD5
    'tf/msg/tfMessage': '94810edda583a504dfda3829e70d7eec',
    'std_msgs/msg/String': '992ce8a1687cec8c8bd883ec73ca41d1',
}


def standard_mismatches():
    """Where the tables above disagree with rosbags' own stores (empty when they agree)."""
    out = []
    latest = get_typestore(Stores.LATEST)
    out += [f'ROS 2: {t} is not built in' for t in sorted(STANDARD_ROS2) if t not in latest.fielddefs]
    noetic = _ros1_store()
    for t in KINDS:
        same = 'tf2_msgs/msg/TFMessage' if t == 'tf/msg/tfMessage' else t
        md5 = noetic.generate_msgdef(same, ros_version=1)[1] if same in noetic.fielddefs else None
        if md5 != STANDARD_ROS1_MD5.get(t):
            out.append(f'ROS 1: {t} has MD5 {md5}, the table {STANDARD_ROS1_MD5.get(t)}')
    return out


class Standard:
    """A connection in the standard layout: its payloads are decoded on the Rust side."""

    standard = True
    trailing = 0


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
    import numpy as np
    return np.ascontiguousarray(array).tobytes()


def f64_bytes(array) -> bytes:
    import numpy as np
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


class TruncatedBag(Exception):
    """A bag whose recorder was killed mid-write, opened without salvaging."""


class Bag:
    def __init__(self, path: str, salvage: bool = False):
        self.path = Path(path)
        p = self.path
        if p.is_file() and p.suffix == '.bag':
            self.ros1 = True
        elif p.is_dir() or p.suffix in ('.db3', '.mcap'):
            self.ros1 = False
        else:
            raise ValueError(f'not a ROS bag (expected a .bag file, a rosbag2 folder with metadata.yaml, or a .db3/.mcap file)')
        # (file, last whole message's log time in ns, what was found) of a salvaged bag
        self.truncation = None
        self.tmp = None  # the private folder of a salvaged copy
        try:
            self.reader = self._open_ros1(p, salvage) if self.ros1 else self._open_ros2(p, salvage)
        except BaseException:
            self._remove_copy()
            raise
        self._base = None  # the built-in typestore, loaded when first needed
        self.decoders = {}  # connection id -> Decoder | str (reason it cannot decode)
        self.iterator = None
        self.decoded = 0
        self.failed = {}  # topic -> (count, first error)

    def _open_ros1(self, p, salvage):
        from rosbags.rosbag1 import Reader, ReaderError
        reader = Reader(p)
        try:
            reader.open()
            return reader
        except ReaderError:
            why = ros1_truncation(p)
            if why is None:
                raise
        if not salvage:
            raise TruncatedBag(f'truncated ROS 1 bag: {why}')
        self.tmp = tempfile.mkdtemp(prefix='tracekit-salvage-')
        copy = Path(self.tmp) / p.name
        messages, last_ns, reason = salvage_ros1(p, copy)
        if not messages:
            raise TruncatedBag(f'truncated ROS 1 bag with no whole message: {reason}')
        reader = Reader(copy)
        reader.open()
        self.truncation = (str(p), last_ns, reason)
        return reader

    def _open_ros2(self, p, salvage):
        from rosbags.rosbag2 import Reader
        wals = wal_files(p) if (p.is_dir() or p.suffix == '.db3') else []
        if wals and not salvage:
            names = ', '.join(w.name for w in wals)
            raise TruncatedBag(f'sqlite3 bag with an un-checkpointed write-ahead log {names} '
                               '(a recorder killed mid-write?)')
        if wals:
            self.tmp = tempfile.mkdtemp(prefix='tracekit-salvage-')
            copy, _, last_ns, reason = salvage_sqlite3(p, self.tmp)
            db = wals[0].with_name(wals[0].name[:-len('-wal')])
            if last_ns is not None:
                self.truncation = (str(db), last_ns, reason)
            p = Path(copy)
        reader = Reader(p)
        reader.open()
        return reader

    def _remove_copy(self):
        if getattr(self, 'tmp', None) is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def __del__(self):
        # a bag dropped without close() (an error right after opening) leaves no copy behind
        self._remove_copy()

    def close(self):
        try:
            self.reader.close()
        finally:
            self._remove_copy()

    @property
    def base(self):
        if self._base is None:
            self._base = _ros1_store() if self.ros1 else get_typestore(Stores.LATEST)
        return self._base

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
        if self.ros1:
            md5 = STANDARD_ROS1_MD5.get(typename)
            standard = md5 is not None and (not conn.digest or conn.digest == md5)
        else:
            standard = typename in STANDARD_ROS2
        if standard:
            self.decoders[key] = Standard()
            return self.decoders[key]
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
            else:
                # (no typestore lookup: the bag's own definition says whether it parses)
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


def open_bag(path: str, salvage: bool = False) -> Bag:
    return Bag(path, salvage)


# --- salvaging bags whose recorder was killed mid-write ----------------------------------------
#
# A ROS 1 bag is written as: magic, a bag header (index_pos = 0 until the bag is closed), chunks
# (each followed by its index data records), then at close the connection and chunk info records
# and the real index_pos. A killed recorder leaves no index (and often half a chunk), which
# rosbags refuses. `salvage_ros1` copies every whole message into a new, indexed bag: whole
# chunks byte for byte, the whole records at the start of a cut chunk as an uncompressed chunk
# (same offsets), and a rebuilt index. A sqlite3 bag keeps its newest transactions in
# `NAME.db3-wal` until they are checkpointed; rosbags opens the database immutable and would not
# see them, so `salvage_sqlite3` copies the storage and applies the log to the copy.

_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_MAGIC = b'#ROSBAG V2.0\n'
# No real record header is this long; a longer one is garbage past the last write.
_MAX_HEADER = 1 << 24


class Cut(Exception):
    """The file ends (or turns to garbage) inside the record at `pos`."""

    def __init__(self, pos: int, what: str, fields=None, data=None):
        super().__init__(f'the file ends inside {what} starting at byte {pos}')
        self.pos, self.fields, self.data = pos, fields, data


def _fields(buf) -> dict:
    out = {}
    i, n = 0, len(buf)
    while i < n:
        if i + 4 > n:
            raise ValueError('a header field is cut')
        (flen,) = _U32.unpack_from(buf, i)
        i += 4
        if i + flen > n:
            raise ValueError('a header field runs past its header')
        field = bytes(buf[i:i + flen])
        i += flen
        eq = field.find(b'=')
        if eq < 0:
            raise ValueError('a header field has no "="')
        out[field[:eq].decode('latin-1')] = field[eq + 1:]
    return out


def _read_record(f):
    """(fields, header bytes, data) of the record at the file's position; None at the end of the
    file; `Cut` when the record is not whole (with what was read of a chunk's data)."""
    pos = f.tell()
    head = f.read(4)
    if not head:
        return None
    if len(head) < 4:
        raise Cut(pos, 'a record')
    (hlen,) = _U32.unpack(head)
    if hlen > _MAX_HEADER:
        raise Cut(pos, 'a record')
    header = f.read(hlen)
    if len(header) < hlen:
        raise Cut(pos, 'a record')
    try:
        fields = _fields(header)
    except ValueError:
        raise Cut(pos, 'a record') from None
    what = 'a chunk' if fields.get('op') == b'\x05' else 'a record'
    size = f.read(4)
    if len(size) < 4:
        raise Cut(pos, what, fields, b'')
    (dlen,) = _U32.unpack(size)
    data = f.read(dlen)
    if len(data) < dlen:
        raise Cut(pos, what, fields, data)
    return fields, header, data


def _record(fields: list, data: bytes) -> bytes:
    header = b''.join(_U32.pack(len(k) + 1 + len(v)) + k.encode() + b'=' + v for k, v in fields)
    return _U32.pack(len(header)) + header + _U32.pack(len(data)) + data


def _bag_header(index_pos: int, conn_count: int, chunk_count: int) -> bytes:
    fields = [('index_pos', _U64.pack(index_pos)), ('conn_count', _U32.pack(conn_count)),
              ('chunk_count', _U32.pack(chunk_count)), ('op', b'\x03')]
    head = len(_record(fields, b''))
    return _record(fields, b' ' * (4096 - head))  # padded to 4096 bytes, as rosbag does


def _time(ns: int) -> bytes:
    return struct.pack('<II', ns // 1_000_000_000, ns % 1_000_000_000)


def _decompress(compression: str, data: bytes, whole: bool):
    """(the decompressed bytes, or the start of them for a cut chunk; whether that is all)."""
    if compression == 'none':
        return data, whole
    if compression == 'bz2':
        import bz2
        d = bz2.BZ2Decompressor()
    elif compression == 'lz4':
        import lz4.frame
        d = lz4.frame.LZ4FrameDecompressor()
    else:
        raise ValueError(f'chunk compression {compression!r} is not supported')
    try:
        return d.decompress(data), d.eof
    except Exception:  # noqa: BLE001 - a broken stream: nothing of it is trusted
        return b'', False


def _chunk_messages(raw, conns):
    """Whole records of a chunk's (start of) data: messages [(conn, time_ns, offset)], and where
    the last whole record ends. Connection records are remembered in `conns`."""
    out = []
    i, n = 0, len(raw)
    while i + 4 <= n:
        (hlen,) = _U32.unpack_from(raw, i)
        if i + 8 + hlen > n:
            break
        try:
            fields = _fields(raw[i + 4:i + 4 + hlen])
        except ValueError:
            break
        (dlen,) = _U32.unpack_from(raw, i + 4 + hlen)
        end = i + 8 + hlen + dlen
        if end > n:
            break
        op = fields.get('op')
        if op == b'\x07' and len(fields.get('conn', b'')) == 4:
            conns.setdefault(_U32.unpack(fields['conn'])[0], bytes(raw[i:end]))
        elif op == b'\x02' and len(fields.get('conn', b'')) == 4 and len(fields.get('time', b'')) == 8:
            conn = _U32.unpack(fields['conn'])[0]
            if conn not in conns:
                break  # a message before its connection: not a bag rosbags could read
            sec, nsec = struct.unpack('<II', fields['time'])
            out.append((conn, sec * 1_000_000_000 + nsec, i))
        i = end
    return out, i


def ros1_truncation(path):
    """Why the ROS 1 bag at `path` looks cut short (no or an incomplete index), or None."""
    path = Path(path)
    size = path.stat().st_size
    with path.open('rb') as f:
        if f.readline() != _MAGIC:
            return None
        try:
            rec = _read_record(f)
        except Cut:
            return 'the file ends inside its bag header'
        if rec is None or rec[0].get('op') != b'\x03':
            return None if rec else 'the file ends after its magic'
        fields = rec[0]
        try:
            (index_pos,) = _U64.unpack(fields['index_pos'])
            (conns,) = _U32.unpack(fields['conn_count'])
            (chunks,) = _U32.unpack(fields['chunk_count'])
        except (KeyError, struct.error):
            return None
        if index_pos == 0:
            return 'no index (the recorder did not close the bag)'
        if index_pos > size:
            return f'no index (it would start at byte {index_pos}, the file ends at byte {size})'
        f.seek(index_pos)
        for _ in range(conns + chunks):
            try:
                if _read_record(f) is None:
                    return f'the index at byte {index_pos} is incomplete (the file ends at byte {size})'
            except Cut as cut:
                return f'the index at byte {index_pos} is incomplete ({cut})'
    return None


def salvage_ros1(src, dst):
    """Write the whole messages of the cut ROS 1 bag `src` as a new indexed bag `dst`.

    Returns (messages, last log time in ns or None, what was found where the bag ends)."""
    src, dst = Path(src), Path(dst)
    conns = {}  # id -> connection record, as the bag has it
    infos = []  # (chunk position, start, end, {conn: count})
    messages, last_ns = 0, None
    with src.open('rb') as f, dst.open('wb') as out:
        if f.readline() != _MAGIC:
            raise ValueError('not a ROS 1 bag (version 2.0)')
        out.write(_MAGIC)
        out.write(_bag_header(0, 0, 0))
        index_pos = 0
        try:
            rec = _read_record(f)
            if rec is not None and len(rec[0].get('index_pos', b'')) == 8:
                (index_pos,) = _U64.unpack(rec[0]['index_pos'])
        except Cut:
            rec = None
        reason = 'no index (the recorder did not close the bag)'
        while rec is not None:
            if index_pos and f.tell() >= index_pos:
                reason = f'the index at byte {index_pos} is incomplete'
                break
            try:
                rec, cut = _read_record(f), None
            except Cut as c:
                rec, cut = None, c
            if rec is not None:
                fields, header, data = rec
            elif cut is None or cut.fields is None:
                if cut is not None:
                    reason = f'no index, and {cut}'
                break
            else:
                reason = f'no index, and {cut}'
                fields, header, data = cut.fields, None, cut.data
            op = fields.get('op')
            if op == b'\x07' and len(fields.get('conn', b'')) == 4 and rec:
                conns.setdefault(_U32.unpack(fields['conn'])[0],
                                 _U32.pack(len(header)) + header + _U32.pack(len(data)) + data)
            if op != b'\x05' or data is None:
                if cut is not None:
                    break
                continue
            compression = fields.get('compression', b'').decode('latin-1')
            raw, whole = _decompress(compression, data, rec is not None)
            found, end = _chunk_messages(raw, conns)
            if not found:
                if cut is not None:
                    break
                continue
            pos = out.tell()
            if rec is not None and whole and end == len(raw):
                out.write(_U32.pack(len(header)) + header + _U32.pack(len(data)) + data)
            else:
                out.write(_record([('compression', b'none'), ('size', _U32.pack(end)),
                                   ('op', b'\x05')], bytes(raw[:end])))
            per_conn = {}
            for conn, t, offset in found:
                per_conn.setdefault(conn, []).append((t, offset))
            for conn, items in per_conn.items():
                out.write(_record(
                    [('ver', _U32.pack(1)), ('conn', _U32.pack(conn)), ('count', _U32.pack(len(items))),
                     ('op', b'\x04')],
                    b''.join(_time(t) + _U32.pack(o) for t, o in items)))
            times = [t for _, t, _ in found]
            infos.append((pos, min(times), max(times), {c: len(v) for c, v in per_conn.items()}))
            messages += len(found)
            last_ns = max(times) if last_ns is None else max(last_ns, max(times))
            if cut is not None:
                break
        index = out.tell()
        for record in conns.values():
            out.write(record)
        for pos, start, end, counts in infos:
            out.write(_record(
                [('ver', _U32.pack(1)), ('chunk_pos', _U64.pack(pos)), ('start_time', _time(start)),
                 ('end_time', _time(end)), ('count', _U32.pack(len(counts))), ('op', b'\x06')],
                b''.join(_U32.pack(c) + _U32.pack(n) for c, n in counts.items())))
        out.seek(len(_MAGIC))
        out.write(_bag_header(index, len(conns), len(infos)))
    return messages, last_ns, reason


def wal_files(path):
    """Non-empty `NAME.db3-wal` files beside the sqlite3 storage of a bag (a folder or a .db3)."""
    path = Path(path)
    dbs = sorted(path.glob('*.db3')) if path.is_dir() else [path]
    return [w for w in (db.with_name(db.name + '-wal') for db in dbs)
            if w.is_file() and w.stat().st_size > 0]


def _count_and_last(db: Path, immutable: bool):
    import sqlite3
    uri = f'file:{db}?immutable=1' if immutable else f'file:{db}'
    con = sqlite3.connect(uri, uri=True)
    try:
        count, last = con.execute('SELECT count(*), max(timestamp) FROM messages').fetchone()
    finally:
        con.close()
    return int(count), (None if last is None else int(last))


def salvage_sqlite3(path, tmp):
    """Copy the sqlite3 bag at `path` (a folder or a .db3) into the folder `tmp` and apply each
    write-ahead log to the copy, so that rosbags (which opens the storage immutable) reads every
    committed message. Returns (the copy's path, messages only in the logs, last log time in ns
    or None, what was found)."""
    import shutil
    import sqlite3
    path, tmp = Path(path), Path(tmp)
    wals = wal_files(path)
    if path.is_dir():
        copy = tmp / path.name
        copy.mkdir()
        files = [p for p in path.iterdir() if p.is_file() and not p.name.endswith('-shm')]
    else:
        copy = tmp / path.name
        files = [path] + wals
    for p in files:
        shutil.copyfile(p, (copy if path.is_dir() else tmp) / p.name)
    recovered, last_ns = 0, None
    for wal in wals:
        db = wal.with_name(wal.name[:-len('-wal')])
        before, _ = _count_and_last(db, immutable=True)
        target = (copy / db.name) if path.is_dir() else copy
        con = sqlite3.connect(target)
        try:
            con.execute('PRAGMA wal_checkpoint(TRUNCATE)')
        finally:
            con.close()
        after, _ = _count_and_last(target, immutable=True)
        recovered += max(after - before, 0)
    dbs = sorted(copy.glob('*.db3')) if path.is_dir() else [copy]
    for db in dbs:
        _, last = _count_and_last(db, immutable=True)
        if last is not None:
            last_ns = last if last_ns is None else max(last_ns, last)
    names = ', '.join(w.name for w in wals)
    reason = (f'un-checkpointed write-ahead log {names} (a recorder killed mid-write?): '
              f'{recovered} message(s) only in the log, applied to a private copy')
    return str(copy), recovered, last_ns, reason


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
    import numpy as np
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
