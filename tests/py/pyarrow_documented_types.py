import sys, glob, os, pyarrow.parquet as pq
root = sys.argv[1]
for path in sorted(glob.glob(os.path.join(root, "**", "*.parquet"), recursive=True)):
    t = pq.read_table(path)
    print(os.path.relpath(path, root), t.num_rows)
    for f in t.schema:
        print("  ", f.name, f.type, f.nullable)
