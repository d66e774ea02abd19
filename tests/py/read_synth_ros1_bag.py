import json, sys, pathlib
from rosbags.highlevel import AnyReader
out = {}
path = pathlib.Path(sys.argv[1]) / "episode_0000.bag"
with AnyReader([path]) as reader:
    for conn, t, raw in reader.messages():
        msg = reader.deserialize(raw, conn.msgtype)
        e = out.setdefault(conn.topic, [conn.msgtype, 0])
        e[1] += 1
        if conn.topic == "/task":
            out["label"] = msg.data
print(json.dumps(out))
