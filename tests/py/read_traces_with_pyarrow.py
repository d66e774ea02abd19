import sys, json, numpy as np, pyarrow.parquet as pq
ds = sys.argv[1]
pts = pq.read_table(ds + "/annotations/points.parquet").to_pydict()
tr = pq.read_table(ds + "/annotations/traces.parquet")
assert tr.schema.field("trace_px").type.list_size == 10, tr.schema
tr = tr.to_pydict()
steps = pq.read_table(ds + "/steps/part-00000.parquet", columns=["episode_index", "frame_index", "observation.state"]).to_pydict()
pix = {}
for e, f, p in zip(pts["episode_index"], pts["frame_index"], pts["point_px"]):
    pix[(e, f)] = p
lengths = {}
for e in pts["episode_index"]:
    lengths[e] = lengths.get(e, 0) + 1
worst = 0.0
for e, f, s in zip(steps["episode_index"], steps["frame_index"], steps["observation.state"]):
    # camera at (0.4, 0, 1.2) looking down: x_c = x - 0.4, y_c = -y, z_c = 1.2 - z
    x, y, z = s[0] - 0.4, -s[1], 1.2 - s[2]
    u, v = 260 * x / z + 159.5, 260 * y / z + 119.5
    p = pix[(e, f)]
    inside = -0.5 <= u < 319.5 and -0.5 <= v < 239.5
    assert (p is not None) == inside, (e, f, p, u, v)
    if p is not None:
        worst = max(worst, abs(p[0] - u), abs(p[1] - v))
mismatch = 0
for e, t, px, fr, va in zip(tr["episode_index"], tr["frame_index"], tr["trace_px"], tr["trace_frames"], tr["trace_valid"]):
    T = lengths[e]
    want = list(t + np.linspace(0, T - t - 1, 5, dtype=int))
    if fr != want:
        mismatch += 1
    for k in range(5):
        p = pix[(e, fr[k])]
        assert va[k] == (p is not None)
        if va[k]:
            assert px[2 * k] == p[0] and px[2 * k + 1] == p[1]
        else:
            assert px[2 * k] != px[2 * k]  # NaN
print(json.dumps({"rows": len(tr["frame_index"]), "worst_px": worst, "mismatch": mismatch}))
