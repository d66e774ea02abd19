import sys, json
from rosbags.highlevel import AnyReader
from pathlib import Path
out = []
with AnyReader([Path(sys.argv[1])]) as r:
    conns = [c for c in r.connections if c.topic == '/tf']
    for c, t, raw in r.messages(connections=conns):
        m = r.deserialize(raw, c.msgtype)
        for tr in m.transforms:
            s = tr.header.stamp
            p, q = tr.transform.translation, tr.transform.rotation
            out.append([t, s.sec * 10**9 + s.nanosec, tr.header.frame_id, tr.child_frame_id,
                        [p.x, p.y, p.z, q.x, q.y, q.z, q.w]])
print(json.dumps(out))
