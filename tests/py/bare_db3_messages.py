import sys, json
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
with AnyReader([Path(sys.argv[1])], default_typestore=get_typestore(Stores.LATEST)) as r:
    print(json.dumps([[t, r.deserialize(raw, c.msgtype).data] for c, t, raw in r.messages()]))
