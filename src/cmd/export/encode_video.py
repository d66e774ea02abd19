# Video encoding of `tracekit export --format lerobot --video`, run by the embedded
# interpreter with PyAV (whose wheel ships FFmpeg). The options are those LeRobot 0.7.1's
# encoder passes (lerobot/datasets/video_utils.py encode_video_frames with configs/video.py
# VideoEncoderConfig.get_codec_options): g (keyframe interval) 2, crf, SVT-AV1 preset 12 with
# fast-decode=0, the mp4 `movflags=faststart`; one frame every 1/fps from pts 0. The pixel
# format is yuv420p (LeRobot's default) or yuv444p (small cameras, docs/export.md); SVT-AV1
# encodes 4:2:0 only, so AV1 in yuv444p goes through libaom (cpu-used 8, row-mt).
import os
from fractions import Fraction

import av
import numpy as np

# SVT-AV1 prints its configuration to stderr unless told to log errors only.
os.environ.setdefault("SVT_LOG", "1")
av.logging.set_level(av.logging.ERROR)

# LeRobot's LIBSVTAV1_DEFAULT_PRESET.
SVTAV1_PRESET = 12
# libaom's fastest good-quality speed (tracekit's AOM_CPU_USED).
AOM_CPU_USED = 8
# (tracekit's codec name, pixel format) -> FFmpeg encoders to try, in order.
ENCODERS = {
    ("av1", "yuv420p"): ["libsvtav1"],
    ("av1", "yuv444p"): ["libaom-av1"],
    ("h264", "yuv420p"): ["libx264", "libopenh264", "h264"],
    ("h264", "yuv444p"): ["libx264"],
}


def available(name, pix_fmt="yuv420p"):
    try:
        codec = av.codec.Codec(name, "w")
    except Exception:
        return False
    formats = codec.video_formats
    return formats is None or pix_fmt in [f.name for f in formats]


def pick_encoder(codec, pix_fmt):
    """The first FFmpeg encoder of `codec` in `pix_fmt` this PyAV has, or None."""
    for name in ENCODERS[(codec, pix_fmt)]:
        if available(name, pix_fmt):
            return name
    return None


def describe():
    """PyAV's version, FFmpeg's, and which of the encoders are present."""
    names = sorted({n for v in ENCODERS.values() for n in v})
    return {
        "av": av.__version__,
        "ffmpeg": ".".join(str(x) for x in av.library_versions.get("libavcodec", ())),
        "encoders": {n: available(n) for n in names},
    }


class Encoder:
    def __init__(self, path, encoder, fps, width, height, crf, gop, pix_fmt):
        self.width, self.height = width, height
        self.out = av.open(path, "w", format="mp4", options={"movflags": "faststart"})
        options = {"g": str(gop), "crf": str(crf)}
        if encoder == "libsvtav1":
            options.update({"preset": str(SVTAV1_PRESET), "svtav1-params": "fast-decode=0"})
        if encoder == "libaom-av1":
            options.update({"cpu-used": str(AOM_CPU_USED), "row-mt": "1"})
        if encoder == "libopenh264":
            # openh264 has no crf; its quality knob is a bit rate.
            options = {"g": str(gop)}
        rate = Fraction(fps).limit_denominator(1001)
        self.stream = self.out.add_stream(encoder, rate=rate, options=options)
        self.stream.pix_fmt = pix_fmt
        self.stream.width = width
        self.stream.height = height
        self.stream.time_base = Fraction(1, 1) / rate
        self.next_pts = 0

    def encode(self, data, count):
        frames = np.frombuffer(data, dtype=np.uint8).reshape(count, self.height, self.width, 3)
        for rgb in frames:
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts = self.next_pts
            self.next_pts += 1
            for packet in self.stream.encode(frame):
                self.out.mux(packet)

    def close(self):
        for packet in self.stream.encode():
            self.out.mux(packet)
        self.out.close()
