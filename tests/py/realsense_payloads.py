import sys, json
from pathlib import Path
from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS1_NOETIC)
md = ts.get_msgdef('sensor_msgs/msg/Image')
out = []
with Reader(sys.argv[1]) as r:
    conns = [c for c in r.connections if c.msgtype == 'sensor_msgs/msg/Image']
    for i, (c, t, raw) in enumerate(r.messages(connections=conns)):
        m, pos = md.deserialize_ros1(raw, 0, md.cls, ts)
        data = Path(sys.argv[2]) / f'{i}.bin'
        data.write_bytes(m.data.tobytes())
        out.append([c.topic, t, m.width, m.height, m.encoding, m.step, len(raw) - pos, str(data)])
print(json.dumps(out))
