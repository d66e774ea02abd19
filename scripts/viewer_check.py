#!/usr/bin/env python3
"""Open an .rrd in the real Rerun viewer, take the viewer's own screenshot, and check it.

    viewer_check.py FILE.rrd --expect EXPECT.json --screenshot OUT.png [--report OUT.json]
    viewer_check.py FILE.rrd --screenshot OUT.png --no-check      (only the screenshot)

The viewer runs in a private X server (Xvfb) with Mesa's software Vulkan driver, at a window
of 1600x1000 points (`rerun --window-size 1600x1000 --screenshot-to`; the viewer saves the
picture at 2 pixels per point, i.e. 3200x2000). Exit status: 0 when every check passes, 1
when one fails (each check is printed with its numbers), 2 when the viewer or the X server
is missing (the caller skips), 3 when the viewer fails to produce a screenshot.

EXPECT.json describes what the viewer must show when it opens (the first episode, paused
at frame 0), in the image's own pixels (Rerun's space: the top-left corner at 0, 0):

    {"image": {"width": W, "height": H, "r": [r0, r_per_px], "g": [g0, g_per_px], "b": b},
     "trace": [[u, v], ...],            # trace points of frame 0, in order (k = 0..K-1)
     "trace_color": [r, g, b], "trace_end_color": [r, g, b],
     "path_color": [r, g, b]}           # the end-effector path in the 3-D view

The third view's image is a gradient (red grows with u, green with v, blue constant), which
the check finds in the screenshot and fits: its position gives the mapping from image pixels
to screen pixels, and comparing the screenshot with the gradient there shows the image is
drawn where it belongs, unflipped and of the right episode and frame.
"""

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WINDOW = "1600x1000"
VIEWER_TIMEOUT_SECS = 120
# The X screen is larger than the window (which the screenshot doubles to 3200x2000) so the
# pointer, which starts at the screen's centre, hovers over nothing.
SCREEN = "6600x4200x24"


def find_viewer(explicit):
    candidates = [explicit] if explicit else []
    here = Path(__file__).resolve().parent.parent
    candidates += [str(here / ".venv" / "bin" / "rerun"), shutil.which("rerun")]
    for c in candidates:
        if c and os.access(c, os.X_OK):
            return c
    return None


def vulkan_driver_present():
    # Mesa's software rasteriser (lavapipe) registers an ICD file.
    for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"):
        p = Path(d)
        if p.is_dir() and any("lvp" in f.name for f in p.iterdir()):
            return True
    return False


def kill_group(proc):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait()


def start_xvfb():
    """Starts Xvfb on a free display; returns (process, ':N')."""
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_fd), "-screen", "0", SCREEN, "-nolisten", "tcp"],
        pass_fds=(write_fd,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    os.close(write_fd)
    number = b""
    deadline = time.monotonic() + 20
    with os.fdopen(read_fd, "rb") as r:
        while not number.endswith(b"\n") and time.monotonic() < deadline:
            chunk = r.read(1)
            if not chunk:
                break
            number += chunk
    if not number.strip().isdigit():
        kill_group(proc)
        raise RuntimeError("Xvfb did not report a display")
    return proc, ":" + number.strip().decode()


def screenshot(viewer, rrd, out):
    """Runs the viewer on `rrd` in a fresh X server and home; returns (ok, log tail)."""
    xvfb, display = start_xvfb()
    home = tempfile.mkdtemp(prefix="tracekit-viewer-home-")
    out = Path(out).resolve()
    if out.exists():
        out.unlink()
    env = dict(os.environ)
    env.update(
        DISPLAY=display,
        HOME=home,  # the viewer keeps UI state (zoom, panel sizes) in ~/.local/share/rerun
        XDG_RUNTIME_DIR=home,
        WGPU_BACKEND="vulkan",
        RUST_LOG="error",  # warnings become notifications drawn over the views
        RERUN_ANALYTICS="false",
    )
    log_path = Path(home) / "viewer.log"
    proc = None
    try:
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(
                [viewer, "--window-size", WINDOW, "--hide-welcome-screen",
                 "--screenshot-to", str(out), str(Path(rrd).resolve())],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
            try:
                # The viewer saves the picture, then exits (with a panic, status 102).
                proc.wait(timeout=VIEWER_TIMEOUT_SECS)
            except subprocess.TimeoutExpired:
                pass
        tail = log_path.read_text(errors="replace")[-3000:]
        return out.exists() and out.stat().st_size > 0, tail
    finally:
        if proc is not None:
            kill_group(proc)
        kill_group(xvfb)
        shutil.rmtree(home, ignore_errors=True)


# ---------------------------------------------------------------------------------------
# Checks on the screenshot (numpy arrays, height x width x 3, uint8).


class Checks:
    def __init__(self):
        self.results = []

    def add(self, name, ok, **numbers):
        self.results.append({"check": name, "ok": bool(ok), **numbers})
        shown = ", ".join(f"{k}={v}" for k, v in numbers.items())
        print(f"{'ok  ' if ok else 'FAIL'} {name}: {shown}")

    @property
    def ok(self):
        return all(r["ok"] for r in self.results)


def near(pixels, color, tol):
    import numpy as np

    return np.all(np.abs(pixels.astype(np.int16) - np.array(color, np.int16)) <= tol, axis=-1)


def find_image(shot, spec):
    """The screen rectangle where the third view's gradient is drawn: the bounding box of the
    pixels whose blue matches the image's constant blue and whose red and green lie in the
    gradient's ranges. Returns (x0, y0, x1, y1) in screenshot pixels, or None."""
    import numpy as np

    w, h = spec["width"], spec["height"]
    r0, dr = spec["r"]
    g0, dg = spec["g"]
    b = spec["b"]
    px = shot.astype(np.int16)
    spread = px.max(axis=-1) - px.min(axis=-1)
    mask = (
        (spread > 12)  # the viewer's own pixels are grey; the gradient is not
        & (np.abs(px[..., 2] - b) <= 12)
        & (px[..., 0] >= r0 - 12) & (px[..., 0] <= r0 + dr * w + 12)
        & (px[..., 1] >= g0 - 12) & (px[..., 1] <= g0 + dg * h + 12)
    )
    # Rows and columns mostly covered by the image (marks drawn over it cover a little).
    rows = np.where(mask.sum(axis=1) > 0.5 * mask.sum(axis=1).max())[0]
    cols = np.where(mask.sum(axis=0) > 0.5 * mask.sum(axis=0).max())[0]
    if len(rows) < 20 or len(cols) < 20:
        return None
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def check(shot, expect, checks):
    import numpy as np

    spec = expect["image"]
    w, h = spec["width"], spec["height"]
    rect = find_image(shot, spec)
    if rect is None:
        checks.add("third view image found", False)
        return
    x0, y0, x1, y1 = rect
    sx, sy = (x1 - x0) / w, (y1 - y0) / h
    checks.add(
        "third view image found",
        abs(sx - sy) / max(sx, sy) < 0.03 and sx > 1.0,
        rect=list(rect),
        scale=[round(sx, 3), round(sy, 3)],
    )

    def to_screen(u, v):
        return x0 + u * sx, y0 + v * sy

    trace = expect["trace"]
    # Keep away from the drawn marks: the trace, its points and the gripper label.
    keep_out = np.zeros(shot.shape[:2], bool)
    yy, xx = np.mgrid[0 : shot.shape[0], 0 : shot.shape[1]]
    for (u, v) in trace:
        cx, cy = to_screen(u, v)
        r = max(60.0, 14.0 * sx)
        keep_out |= (xx - cx) ** 2 + (yy - cy) ** 2 < r * r

    # 1. The image's pixels where the image is: a grid of samples against the gradient.
    r0, dr = spec["r"]
    g0, dg = spec["g"]
    errors = []
    for u in np.linspace(0.05 * w, 0.95 * w, 24):
        for v in np.linspace(0.05 * h, 0.95 * h, 18):
            x, y = to_screen(u, v)
            xi, yi = int(x), int(y)
            if keep_out[yi, xi]:
                continue
            want = np.array([r0 + dr * u, g0 + dg * v, spec["b"]])
            errors.append(np.abs(shot[yi, xi].astype(float) - want).max())
    errors = np.array(errors)
    checks.add(
        "third view pixels match the image",
        len(errors) >= 200 and np.mean(errors <= 16) >= 0.95,
        samples=len(errors),
        within_16=round(float(np.mean(errors <= 16)), 3),
        median_error=round(float(np.median(errors)), 1),
    )

    # 2. Trace-coloured pixels along the projected trace, between its points.
    line = expect["trace_color"]
    cyan = near(shot, line, 40)
    hits, samples = 0, 0
    for (ua, va), (ub, vb) in zip(trace, trace[1:]):
        for t in np.linspace(0.3, 0.7, 9):
            x, y = to_screen(ua + t * (ub - ua), va + t * (vb - va))
            xi, yi = int(round(x)), int(round(y))
            samples += 1
            hits += bool(cyan[yi - 3 : yi + 4, xi - 3 : xi + 4].any())
    checks.add(
        "trace line along the projected trace",
        samples > 0 and hits / samples >= 0.9,
        samples=samples,
        hits=hits,
    )
    end = expect["trace_end_color"]
    ux, vy = to_screen(*trace[-1])
    patch = shot[int(vy) - 3 : int(vy) + 4, int(ux) - 3 : int(ux) + 4].reshape(-1, 3)
    checks.add(
        "last trace point in the end colour",
        near(patch, end, 45).mean() >= 0.5,
        at=[int(ux), int(vy)],
        mean_rgb=[int(c) for c in patch.mean(axis=0)],
        want=end,
    )
    # The gripper label: near-white text just below the point's box.
    gx, gy = to_screen(*trace[0])
    box = shot[int(gy) : int(gy) + 120, int(gx) - 80 : int(gx) + 80]
    white = int(near(box, [240, 240, 240], 30).sum())
    checks.add("gripper label text below the point", white >= 40, white_pixels=white)

    # 3. The 3-D view: right of the third view's column, in the top rows. It must not be
    # black, and the end-effector path must be in it, clear of its edges.
    path = near(shot, expect["path_color"], 40)
    path[:, : x1 + 20] = False
    ys, xs = np.nonzero(path)
    if len(xs) < 30:
        checks.add("end-effector path in the 3-D view", False, path_pixels=int(len(xs)))
        return
    px0, px1, py0, py1 = xs.min(), xs.max(), ys.min(), ys.max()
    region = shot[max(py0 - 60, 0) : py1 + 60, max(px0 - 60, 0) : px1 + 60].astype(float)
    luminance = region.mean(axis=-1)
    checks.add(
        "3-D view is not black",
        np.mean(luminance > 12) > 0.9 and luminance.mean() > 20,
        mean_luminance=round(float(luminance.mean()), 1),
        lit_fraction=round(float(np.mean(luminance > 12)), 3),
    )
    checks.add(
        "end-effector path in the 3-D view",
        len(xs) >= 30,
        path_pixels=int(len(xs)),
        bbox=[int(px0), int(py0), int(px1), int(py1)],
    )
    bounds = panel_bounds(shot, (px0 + px1) // 2, (py0 + py1) // 2)
    if bounds is not None:
        bx0, by0, bx1, by1 = bounds
        margin = min(px0 - bx0, py0 - by0, bx1 - px1, by1 - py1)
        checks.add(
            "whole path inside the 3-D view",
            margin >= 10,
            panel=list(bounds),
            margin_px=int(margin),
        )
    else:
        checks.add("whole path inside the 3-D view", False, panel=None)


def panel_bounds(shot, cx, cy):
    """The 3-D view's drawing area around (cx, cy): from the centre, walk outwards along
    the row and the column until the pixels turn into the viewer's flat panel chrome (a run
    of identical grey pixels, which the 3-D view's gradient background never has)."""
    import numpy as np

    def flat_run(values, start, step):
        i = start
        while 0 <= i + 8 * step < len(values):
            run = values[i : i + 8 * step : step] if step > 0 else values[i + 8 * step + 1 : i + 1]
            grey = np.all(np.abs(run.astype(int) - run[:, :1].astype(int)) <= 2)
            same = np.all(np.abs(run.astype(int) - run[0].astype(int)) <= 1)
            if grey and same:
                return i
            i += step
        return i

    row = shot[cy]
    col = shot[:, cx]
    x0 = flat_run(row, cx, -1)
    x1 = flat_run(row, cx, 1)
    y0 = flat_run(col, cy, -1)
    y1 = flat_run(col, cy, 1)
    if x1 - x0 < 100 or y1 - y0 < 100:
        return None
    return int(x0), int(y0), int(x1), int(y1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rrd")
    ap.add_argument("--screenshot", required=True)
    ap.add_argument("--expect")
    ap.add_argument("--report")
    ap.add_argument("--rerun", help="the viewer binary (default: .venv/bin/rerun, PATH)")
    ap.add_argument("--no-check", action="store_true")
    args = ap.parse_args()
    if not args.no_check and not args.expect:
        ap.error("--expect is needed unless --no-check is given")

    viewer = find_viewer(args.rerun)
    missing = [
        name
        for name, present in (
            ("Xvfb", shutil.which("Xvfb") is not None),
            ("Mesa's software Vulkan driver (mesa-vulkan-drivers)", vulkan_driver_present()),
            ("the Rerun viewer (.venv/bin/rerun)", viewer is not None),
        )
        if not present
    ]
    if missing:
        print("viewer check skipped: missing " + ", ".join(missing))
        return 2

    import numpy as np
    from PIL import Image

    expect = None if args.no_check else json.loads(Path(args.expect).read_text())
    # The viewer takes its screenshot a fixed number of frames after it starts; on a
    # loaded machine the file may not be drawn yet. A screenshot without the third view's
    # image at all is taken once more; every check then runs on the second one.
    for attempt in (1, 2):
        start = time.monotonic()
        try:
            ok, log = screenshot(viewer, args.rrd, args.screenshot)
        except (OSError, RuntimeError) as err:
            print(f"could not run the viewer: {err}")
            return 3
        secs = time.monotonic() - start
        if not ok:
            print(f"the viewer wrote no screenshot in {secs:.0f} s; its log ends:\n{log}")
            return 3
        print(f"screenshot {args.screenshot} in {secs:.1f} s")
        if expect is None:
            return 0
        shot = np.asarray(Image.open(args.screenshot).convert("RGB"))
        if attempt == 1 and find_image(shot, expect["image"]) is None:
            print("the third view is not drawn yet: taking the screenshot again")
            continue
        break
    checks = Checks()
    check(shot, expect, checks)
    if args.report:
        Path(args.report).write_text(json.dumps(
            {"screenshot_secs": round(secs, 1), "attempts": attempt,
             "size": list(shot.shape[1::-1]), "checks": checks.results}, indent=1))
    return 0 if checks.ok else 1

if __name__ == "__main__":
    sys.exit(main())
