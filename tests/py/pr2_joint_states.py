import sys, json
from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS1_NOETIC)
out = []
with Reader(sys.argv[1]) as r:
    for i, (c, t, raw) in enumerate(r.messages()):
        if i in (0, 799, 1597):
            m = ts.deserialize_ros1(raw, 'sensor_msgs/msg/JointState')
            out.append([i, t, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, list(m.name),
                        m.position.tolist(), m.velocity.tolist()])
print(json.dumps(out))
