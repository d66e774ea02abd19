import sys, json, hashlib
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
out = {}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, m in r.iter_decoded_messages(topics=["/image", "/compressed_image", "/camera_info", "/joint_state"]):
        t = channel.topic
        if t == "/image":
            out[t] = dict(w=m.width, h=m.height, enc=m.encoding, step=m.step, sha=hashlib.sha256(bytes(m.data)).hexdigest(), stamp=m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
        elif t == "/compressed_image":
            out[t] = dict(fmt=m.format, n=len(m.data), sha=hashlib.sha256(bytes(m.data)).hexdigest())
        elif t == "/camera_info":
            out[t] = dict(w=m.width, h=m.height, model=m.distortion_model, d=list(m.d), k=list(m.k), p=list(m.p))
        else:
            out.setdefault(t, []).append(dict(names=list(m.name), pos=list(m.position), stamp=m.header.stamp.sec * 10**9 + m.header.stamp.nanosec))
print(json.dumps(out))
