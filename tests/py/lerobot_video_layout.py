import sys, json, av, pyarrow.parquet as pq
out, images = sys.argv[1], sys.argv[2]
problems = []
info = json.load(open(out + "/meta/info.json"))
if info["video_path"] != "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4": problems.append("video_path")
data = pq.read_table(out + "/data/chunk-000/file-000.parquet")
if any(n.startswith("observation.images.") for n in data.column_names): problems.append("images in the data files")
ep = pq.read_table(out + "/meta/episodes/chunk-000/file-000.parquet").to_pylist()
# Everything but the cameras equals the image export.
ref = pq.read_table(images + "/data/chunk-000/file-000.parquet")
for name in data.column_names:
    if data.column(name).to_pylist() != ref.column(name).to_pylist() and name != "observation.visual_trace": problems.append(f"column {name} differs")
for key in ["observation.images.third_view", "observation.images.wrist"]:
    f = info["features"][key]
    if f["dtype"] != "video": problems.append(f"{key} dtype")
    i = f["info"]
    # 40x30 cameras: --pix-fmt auto stores cameras smaller than 640x480 as yuv444p.
    if (i["video.codec"], i["video.pix_fmt"], i["video.g"], i["video.crf"]) != ("h264", "yuv444p", 2, 20): problems.append(f"{key} info {i}")
    for e in ep:
        path = out + "/" + info["video_path"].format(video_key=key, chunk_index=e[f"videos/{key}/chunk_index"], file_index=e[f"videos/{key}/file_index"])
        if e[f"videos/{key}/from_timestamp"] != 0.0 or abs(e[f"videos/{key}/to_timestamp"] - e["length"] / info["fps"]) > 1e-9: problems.append("video time range")
        with av.open(path) as c:
            s = c.streams.video[0]
            if (s.width, s.height) != (f["shape"][1], f["shape"][0]): problems.append(f"{path} size")
            if s.format.name != i["video.pix_fmt"]: problems.append(f"{path}: {s.format.name}, info.json {i['video.pix_fmt']}")
            frames = list(c.decode(video=0))
            if len(frames) != e["length"]: problems.append(f"{path}: {len(frames)} frames, episode {e['length']}")
            times = [float(fr.pts * fr.time_base) for fr in frames]
            if any(abs(t - k / info["fps"]) > 1e-6 for k, t in enumerate(times)): problems.append(f"{path}: frame times {times[:4]}")
            keys = [k for k, fr in enumerate(frames) if fr.key_frame]
            if keys[:3] != [0, 2, 4]: problems.append(f"{path}: keyframes {keys[:6]}")
print(json.dumps({"problems": problems}))
