import json, sys
from pathlib import Path
p = Path(sys.argv[1])
if p.suffix == '.bag':
    from rosbags.rosbag1 import Reader
else:
    from rosbags.rosbag2 import Reader
counts = {}
with Reader(p) as r:
    for c in r.connections:
        counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
print(json.dumps(counts))
