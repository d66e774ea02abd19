import sys, glob, datasets, PIL.Image
ds = datasets.load_dataset("parquet", data_files=sorted(glob.glob(sys.argv[1] + "/steps/*.parquet")), split="train", cache_dir=sys.argv[2])
row = ds[0]
assert isinstance(row["observation.images.third_view"], PIL.Image.Image), type(row["observation.images.third_view"])
assert row["observation.images.wrist"].size == (64, 48)
assert len(row["observation.state"]) == 8 and len(row["action"]) == 7
print(len(ds))
