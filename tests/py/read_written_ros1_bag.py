import sys, json
from pathlib import Path
from rosbags.highlevel import AnyReader
with AnyReader([Path(sys.argv[1])]) as r:
    out = {c.topic: [c.msgtype, c.msgcount] for c in r.connections}
    for c, t, raw in r.messages():
        r.deserialize(raw, c.msgtype)
print(json.dumps(out))
