import json, sys
import rerun.experimental as rrx
reader = rrx.RrdReader(sys.argv[1])
out = {"blueprints": len(reader.blueprints()), "recordings": [], "layout": {}}
for store in reader.blueprints():
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        for n in batch.schema.names:
            if n.startswith(("TimePanelBlueprint:", "PanelBlueprint:", "EyeControls3D:")):
                key = chunk.entity_path.split("/")[-1] + "." + n.split(":")[1]
                out["layout"][key] = batch.column(n).to_pylist()[0]
for store in reader.recordings():
    rec = {"name": None, "rows": {}, "static": {}, "trace": {}, "trace_points": {}, "gripper": {}}
    for chunk in reader.stream(store=store).to_chunks():
        path = chunk.entity_path
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if path == "/__properties":
            for n in names:
                if n.endswith(":name"):
                    name = batch.column(n).to_pylist()[0]
                    rec["name"] = name[0] if isinstance(name, list) else name
            continue
        key = "static" if chunk.is_static else "rows"
        rec[key][path] = rec[key].get(path, 0) + chunk.num_rows
        if chunk.is_static:
            continue
        frames = batch.column("frame_index").to_pylist()
        for target, comp in (("trace", "LineStrips2D:strips"), ("trace_points", "Points2D:positions"), ("gripper", "Points2D:positions")):
            want = {"trace": "/world/third_view/image/trace", "trace_points": "/world/third_view/image/trace_points", "gripper": "/world/third_view/image/gripper"}[target]
            if path == want and comp in names:
                for f, v in zip(frames, batch.column(comp).to_pylist()):
                    rec[target][str(f)] = v
    out["recordings"].append(rec)
out["recordings"].sort(key=lambda r: r["name"] or "")
print(json.dumps(out))
