import json, sys, pathlib
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
rec = pathlib.Path(sys.argv[1])
frames = rec / "frames"
frames.mkdir(exist_ok=True)
out = {}
for path in sorted(rec.glob("*.mcap")):
    topics, info = {}, {"stamps": []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            t = topics.setdefault(channel.topic, [schema.name, 0])
            t[1] += 1
            if channel.topic == "/camera/third_view/image/compressed":
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                info["stamps"].append(stamp)
                (frames / f"{path.stem}_{stamp}.jpg").write_bytes(bytes(msg.data))
                info["format"] = msg.format
            elif channel.topic in ("/task", "/episode/outcome"):
                info[channel.topic] = msg.data
            elif channel.topic == "/tf_static":
                tr = msg.transforms[0]
                info["tf"] = [tr.header.frame_id, tr.child_frame_id]
            elif channel.topic == "/gripper/joint_states":
                info["joint"] = list(msg.name)
            elif channel.topic == "/ee_pose":
                info["ee_frame"] = msg.header.frame_id
    info["topics"] = topics
    out[path.stem] = info
print(json.dumps(out))
