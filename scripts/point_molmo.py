#!/usr/bin/env python3
"""Point to the robot gripper in the frames `tracekit frames` wrote, with Molmo or Molmo2.

Runs on a GPU machine with torch and transformers (not part of tracekit's .venv):

    pip install torch torchvision transformers accelerate pillow einops
    python scripts/point_molmo.py FRAMES_DIR --model allenai/Molmo2-8B --out answers.jsonl

FRAMES_DIR is the output of `tracekit frames DATASET --out FRAMES_DIR`. Every row of
FRAMES_DIR/frames.jsonl is written to --out unchanged plus an "answer" key holding the model's
raw text (e.g. `<points coords="1 1 512 384">robot gripper</points>`), which
`tracekit annotate DATASET --method fit --import-points answers.jsonl` parses. Rows already in
--out are kept (a re-run resumes); the file is rewritten atomically after each batch.

Contract (what tracekit needs, whatever model answers): one JSON object per line with the
frames.jsonl keys `episode` and `frame`, and either `answer` (Molmo `<point x= y=>` percent,
Molmo2 `<points coords=...>` on 0..1000, or text without a point for "no gripper") or `x`, `y`
in stored-image pixels. This script is not exercised by tracekit's tests: installing torch and
downloading a multi-GB checkpoint is out of reach of the test machines.
"""

import argparse
import json
import os
import sys
from pathlib import Path


def load(model_id, dtype):
    import torch  # noqa: F401  (imported for its side effects on transformers)
    from transformers import AutoProcessor

    processor = AutoProcessor.from_pretrained(
        model_id, trust_remote_code=True, torch_dtype=dtype, device_map="auto"
    )
    if "molmo2" in model_id.lower():
        from transformers import AutoModelForImageTextToText

        model = AutoModelForImageTextToText.from_pretrained(
            model_id, trust_remote_code=True, torch_dtype=dtype, device_map="auto"
        )
        return "molmo2", processor, model
    from transformers import AutoModelForCausalLM

    model = AutoModelForCausalLM.from_pretrained(
        model_id, trust_remote_code=True, torch_dtype=dtype, device_map="auto"
    )
    return "molmo", processor, model


def answer(kind, processor, model, image, prompt, max_new_tokens):
    import torch

    if kind == "molmo2":
        messages = [
            {
                "role": "user",
                "content": [
                    {"type": "text", "text": prompt},
                    {"type": "image", "image": image},
                ],
            }
        ]
        inputs = processor.apply_chat_template(
            messages,
            tokenize=True,
            add_generation_prompt=True,
            return_tensors="pt",
            return_dict=True,
        )
        inputs = {k: v.to(model.device) for k, v in inputs.items()}
        with torch.inference_mode():
            ids = model.generate(**inputs, max_new_tokens=max_new_tokens)
    else:
        from transformers import GenerationConfig

        inputs = processor.process(images=[image], text=prompt)
        inputs = {k: v.to(model.device).unsqueeze(0) for k, v in inputs.items()}
        with torch.inference_mode():
            ids = model.generate_from_batch(
                inputs,
                GenerationConfig(max_new_tokens=max_new_tokens, stop_strings="<|endoftext|>"),
                tokenizer=processor.tokenizer,
            )
    tokens = ids[0, inputs["input_ids"].size(1):]
    return processor.tokenizer.decode(tokens, skip_special_tokens=True)


def write_atomic(path, rows):
    tmp = path.with_name(f".{path.name}.partial")
    with open(tmp, "w") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("frames", type=Path, help="the folder `tracekit frames` wrote")
    ap.add_argument("--model", default="allenai/Molmo2-8B", help="allenai/Molmo2-8B, allenai/Molmo-7B-D-0924, ...")
    ap.add_argument("--out", type=Path, required=True, help="answers.jsonl to write")
    ap.add_argument("--prompt", default="Point to the robot gripper.")
    ap.add_argument("--dtype", default="auto")
    ap.add_argument("--max-new-tokens", type=int, default=200)
    ap.add_argument("--save-every", type=int, default=16, help="rows between atomic rewrites of --out")
    args = ap.parse_args()

    from PIL import Image

    index = args.frames / "frames.jsonl"
    rows = [json.loads(line) for line in index.read_text().splitlines() if line.strip()]
    done = {}
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["episode"], r["frame"])] = r
    kind, processor, model = load(args.model, args.dtype)
    out = []
    for i, row in enumerate(rows):
        key = (row["episode"], row["frame"])
        if key in done and "answer" in done[key]:
            out.append(done[key])
            continue
        image = Image.open(args.frames / row["file"]).convert("RGB")
        text = answer(kind, processor, model, image, args.prompt, args.max_new_tokens)
        out.append(dict(row, answer=text, model=args.model, prompt=args.prompt))
        if len(out) % args.save_every == 0:
            seen = {(r["episode"], r["frame"]) for r in out}
            write_atomic(args.out, out + [r for k, r in done.items() if k not in seen])
        print(f"{i + 1}/{len(rows)} episode {row['episode']} frame {row['frame']}: {text!r}", file=sys.stderr)
    write_atomic(args.out, out)


if __name__ == "__main__":
    main()
