"""The same frames encoded with the same options by PyAV (the export's encoder) and by Debian's
FFmpeg through ffmpeg-next (this crate): frames/s, bytes, PSNR (RGB, decoded as LeRobot's pyav
backend does: `to_ndarray(format="rgb24")`).

    .venv/bin/python benches/ffmpeg-binding/compare.py DATASET CAMERA BENCH_BINARY [EPISODES]

DATASET is a tracekit dataset; the first EPISODES (all) episodes of CAMERA are concatenated
into one clip. Prints one JSON line per (encoder, pixel format, binding).
"""
import io, json, math, os, subprocess, sys, tempfile, time
from fractions import Fraction

import av
import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
from PIL import Image

os.environ.setdefault("SVT_LOG", "1")
av.logging.set_level(av.logging.ERROR)

# The options tracekit's encode_video.py passes (g 2, crf 30; SVT-AV1 preset 12; libaom
# cpu-used 8 with row-mt), and the threads PyAV leaves to the encoder.
CASES = [
    ("libsvtav1", "yuv420p", {"g": "2", "crf": "30", "preset": "12", "svtav1-params": "fast-decode=0"}),
    ("libaom-av1", "yuv444p", {"g": "2", "crf": "30", "cpu-used": "8", "row-mt": "1"}),
    ("libx264", "yuv420p", {"g": "2", "crf": "30"}),
    ("libx264", "yuv444p", {"g": "2", "crf": "30"}),
]


def frames(dataset, camera, episodes):
    col = f"observation.images.{camera}"
    out = []
    for part in sorted(os.listdir(f"{dataset}/steps")):
        t = pq.read_table(f"{dataset}/steps/{part}", columns=["episode_index", col])
        keep = sorted(set(t.column("episode_index").to_pylist()))[:episodes]
        t = t.filter(pc.is_in(t.column("episode_index"), value_set=__import__("pyarrow").array(keep)))
        out += [np.asarray(Image.open(io.BytesIO(v["bytes"])).convert("RGB")) for v in t.column(col).to_pylist()]
    return np.stack(out)


def pyav_encode(rgb, encoder, pix_fmt, options, path):
    n, h, w, _ = rgb.shape
    t0 = time.perf_counter()
    out = av.open(path, "w", format="mp4", options={"movflags": "faststart"})
    st = out.add_stream(encoder, rate=30, options=options)
    st.pix_fmt, st.width, st.height, st.time_base = pix_fmt, w, h, Fraction(1, 30)
    for i, f in enumerate(rgb):
        fr = av.VideoFrame.from_ndarray(f, format="rgb24")
        fr.pts = i
        for p in st.encode(fr):
            out.mux(p)
    for p in st.encode():
        out.mux(p)
    out.close()
    return time.perf_counter() - t0


def psnr(path, rgb):
    with av.open(path) as c:
        dec = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
    assert dec.shape == rgb.shape, (dec.shape, rgb.shape)
    mse = ((dec.astype(np.float64) - rgb.astype(np.float64)) ** 2).reshape(len(rgb), -1).mean(1)
    return float(np.mean(10 * np.log10(255.0**2 / np.maximum(mse, 1e-12))))


def main():
    dataset, camera, binary = sys.argv[1:4]
    episodes = int(sys.argv[4]) if len(sys.argv) > 4 else 1 << 30
    rgb = frames(dataset, camera, episodes)
    n, h, w, _ = rgb.shape
    tmp = tempfile.mkdtemp()
    raw = os.path.join(tmp, "frames.rgb")
    rgb.tofile(raw)
    for encoder, pix_fmt, options in CASES:
        for binding in ["pyav", "ffmpeg-next"]:
            path = os.path.join(tmp, f"{binding}.mp4")
            if binding == "pyav":
                if encoder not in av.codecs_available:
                    continue
                secs = pyav_encode(rgb, encoder, pix_fmt, options, path)
                lib = "PyAV %s, libavcodec %s" % (av.__version__, ".".join(map(str, av.library_versions["libavcodec"])))
            else:
                args = [binary, raw, str(w), str(h), encoder, pix_fmt, path] + [f"{k}={v}" for k, v in options.items()]
                r = subprocess.run(args, capture_output=True, text=True)
                if r.returncode != 0:
                    print(json.dumps({"binding": binding, "encoder": encoder, "pix_fmt": pix_fmt, "error": r.stderr.strip()[-300:]}), flush=True)
                    continue
                secs = json.loads(r.stdout)["seconds"]
                lib = "ffmpeg-next, Debian libavcodec"
            print(json.dumps({
                "binding": binding, "lib": lib, "encoder": encoder, "pix_fmt": pix_fmt, "size": f"{w}x{h}",
                "frames": n, "frames_per_s": round(n / secs, 1), "bytes": os.path.getsize(path),
                "psnr_db": round(psnr(path, rgb), 2),
            }), flush=True)
    os.remove(raw)


if __name__ == "__main__":
    main()
