import sys, json
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.LATEST)
out = []
with Reader(sys.argv[1]) as r:
    conns = [c for c in r.connections if c.topic == '/topic']
    for c, t, raw in r.messages(connections=conns):
        out.append([t, ts.deserialize_cdr(raw, c.msgtype).data])
print(json.dumps(out))
