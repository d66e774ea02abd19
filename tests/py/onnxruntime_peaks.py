import json, sys, numpy as np, onnxruntime as ort
model, path, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
x = np.fromfile(path, dtype=np.uint8).reshape(n, 224, 224, 3).astype(np.float32)
x = (x * np.float32(0.00392156862745098)).transpose(0, 3, 1, 2).copy()
sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
heat = sess.run(["heatmap"], {"image": x})[0][:, 0]
out = []
for h in heat:
    i, j = np.unravel_index(np.argmax(h), h.shape)
    peak = float(h[i, j])
    floor = 0.5 * max(peak, 0.0)
    sw = si = sj = 0.0
    for a in range(max(i - 2, 0), min(i + 3, h.shape[0])):
        for b in range(max(j - 2, 0), min(j + 3, h.shape[1])):
            w = max(float(h[a, b]) - floor, 0.0)
            sw += w; si += w * a; sj += w * b
    out.append([4.0 * sj / sw, 4.0 * si / sw, peak])
print(json.dumps(out))
