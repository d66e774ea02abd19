"""Record scripted robosuite demonstrations the way a robosuite/robomimic user has them.

    .venv-sim/bin/python scripts/sim/record.py --out DIR [--tasks can,milk,bread,cereal]
        [--demos 4] [--size 128] [--seed 0] [--max-steps 400] [--mask-demos 1]

1. Collection, robosuite's own path: the scripted demonstrator of scene.py drives
   PickPlaceOne (all four objects, one target) inside robosuite's DataCollectionWrapper, and
   robosuite's `gather_demonstrations_as_hdf5` (robosuite/scripts/collect_human_demonstrations.py)
   keeps the successful demonstrations in its raw format: DIR/raw/<task>/demo.hdf5 with
   `data/demo_N/{states, actions}` and the `model_file` MJCF of each.
2. Observations, robomimic's path (robomimic/scripts/dataset_states_to_obs.py): each demo is
   reset to its model and stepped through its states; the observations are written to
   DIR/<put_the_can_in_its_bin>_demo.hdf5 in robomimic's layout (`data/demo_N/obs/
   {agentview_image, robot0_eye_in_hand_image, robot0_eef_pos, robot0_eef_quat,
   robot0_gripper_qpos, robot0_joint_pos}`, `actions`, `states`, `rewards`, `dones`,
   `model_file`; `data` attrs `env_args`, `total`). Images are robosuite's (OpenGL: upside down).
3. Ground truth for the checks, beside the data (DIR/ground_truth.json): per demo and frame,
   robosuite's own projection of the end-effector site into the third view
   (camera_utils.get_camera_transform_matrix, not rounded; [x, y] in the stored image's pixel
   coordinates, the centre of the top-left stored pixel at (0, 0), as tracekit's annotations) and the centre of the
   rendered fingertip pads in the segmentation mask, when both pads are visible.
   DIR/sim.json describes the scene for `tracekit train --closed-loop DIR`, and the scripted
   success rate per task.
"""

import argparse
import json
import logging
import os
import shutil
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import h5py  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scene  # noqa: E402

logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
from robosuite.scripts.collect_human_demonstrations import gather_demonstrations_as_hdf5  # noqa: E402
from robosuite.utils import camera_utils  # noqa: E402
from robosuite.wrappers import DataCollectionWrapper  # noqa: E402


def collect(obj, demos, seed, max_steps, raw_dir):
    """Scripted demonstrations through robosuite's data-collection wrapper; returns the
    attempts and successes."""
    env = scene.make_env(obj, cameras=False, seed=seed)
    work = tempfile.mkdtemp(prefix="tracekit-sim-collect-")
    wrapped = DataCollectionWrapper(env, work)
    attempts = successes = 0
    try:
        while successes < demos and attempts < 3 * demos:
            attempts += 1
            wrapped.reset()
            demonstrator = scene.Demonstrator(env, obj)
            for _ in range(max_steps):
                wrapped.step(demonstrator.act())
                if env._check_success():
                    successes += 1
                    break
        wrapped.close()
        env_info = json.dumps(
            {
                "env_name": type(env).__name__,
                "robots": ["Panda"],
                "controller_configs": env.robots[0].composite_controller_config,
                "target": obj,
            },
            default=str,
        )
        os.makedirs(raw_dir, exist_ok=True)
        gather_demonstrations_as_hdf5(work, raw_dir, env_info)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return attempts, successes


def gripper_geoms(env):
    """The rendered geoms of the hand and of the two fingers."""
    m = env.sim.model
    ids = {m.geom(g).name: g for g in range(m.ngeom)}
    names = ["gripper0_right_hand_visual", "gripper0_right_finger1_visual", "gripper0_right_finger2_visual"]
    missing = [n for n in names if n not in ids]
    if missing:
        raise RuntimeError(f"the Panda gripper has no geom {missing}")
    return [ids[n] for n in names]


def render(obj, raw_path, out_path, size, gt, mask_demos):
    """robomimic's dataset_states_to_obs: replay the states, write the observations. The
    first `mask_demos` demos also render the third view's segmentation (for the fingertip
    check of ground_truth.json), which costs a third render per frame."""
    plain = scene.make_env(obj, cameras=True, size=size)
    masked = scene.make_env(obj, cameras=True, size=size, segmentation=True) if mask_demos > 0 else None
    src = h5py.File(raw_path, "r")
    names = sorted(src["data"].keys(), key=lambda n: int(n.split("_")[1]))
    tmp = out_path + ".tmp"
    dst = h5py.File(tmp, "w")
    data = dst.create_group("data")
    total = 0
    for index, name in enumerate(names):
        env = masked if index < mask_demos else plain
        demo = src["data"][name]
        states = np.array(demo["states"])
        actions = np.array(demo["actions"])
        xml = demo.attrs["model_file"]
        env.reset_from_xml_string(xml)
        env.sim.reset()
        scene.fast_rendering(env)
        pads = gripper_geoms(env)
        obs_lists = {}
        rewards, projections, fingertips = [], [], []
        for t, state in enumerate(states):
            env.sim.set_state_from_flattened(state)
            env.sim.forward()
            obs = env._get_observations(force_update=True)
            for key in (
                "agentview_image",
                "robot0_eye_in_hand_image",
                "robot0_eef_pos",
                "robot0_eef_quat",
                "robot0_gripper_qpos",
                "robot0_joint_pos",
            ):
                obs_lists.setdefault(key, []).append(np.array(obs[key]))
            rewards.append(env.reward())
            projections.append(project(env, obs["robot0_eef_pos"], size))
            seg = obs.get(f"{scene.THIRD_VIEW}_segmentation_element")
            fingertips.append(None if seg is None else pad_centre(seg, pads))
        group = data.create_group(name)
        group.attrs["model_file"] = xml
        group.attrs["num_samples"] = len(states)
        group.create_dataset("states", data=states)
        group.create_dataset("actions", data=actions)
        group.create_dataset("rewards", data=np.array(rewards, dtype=np.float64))
        dones = np.zeros(len(states), dtype=np.int64)
        dones[-1] = 1
        group.create_dataset("dones", data=dones)
        obs_group = group.create_group("obs")
        for key, values in obs_lists.items():
            obs_group.create_dataset(key, data=np.stack(values))
        total += len(states)
        gt[name] = {"projection": projections, "fingertips": fingertips}
    data.attrs["total"] = total
    data.attrs["env_args"] = json.dumps(
        {
            "env_name": type(plain).__name__,
            "type": 1,
            "env_kwargs": {
                "target": obj,
                "robots": "Panda",
                "control_freq": scene.CONTROL_FREQ,
                "camera_names": [scene.THIRD_VIEW, scene.WRIST],
                "camera_heights": size,
                "camera_widths": size,
            },
        }
    )
    dst.close()
    src.close()
    os.replace(tmp, out_path)
    for env in (plain, masked):
        if env is not None:
            env.close()
    return len(names)


def project(env, point, size):
    """robosuite's projection of a world point into the third view, unrounded, as [x, y] in
    the stored (upside-down) image with the centre of its top-left pixel at (0, 0).
    camera_utils' matrix (principal point at W/2, H/2) gives the upright image's column and
    row measured from its edges; the pixel centres sit half a pixel in, and OpenGL's rows are
    stored bottom first."""
    m = camera_utils.get_camera_transform_matrix(env.sim, scene.THIRD_VIEW, size, size)
    p = m @ np.append(point, 1.0)
    col, row = p[0] / p[2], p[1] / p[2]
    return [float(col) - 0.5, float(size) - 0.5 - float(row)]


def pad_centre(seg, geoms):
    """The midpoint of the two rendered fingertips in the stored segmentation image, or None
    when the hand or a finger is hidden. A fingertip is the centroid of the quarter of the
    finger's pixels farthest from the hand's centroid."""
    seg = np.asarray(seg)[..., -1]
    hand, fingers = geoms[0], geoms[1:]
    hy, hx = np.nonzero(seg == hand)
    if len(hx) < 4:
        return None
    hc = np.array([hx.mean(), hy.mean()])
    tips = []
    for g in fingers:
        ys, xs = np.nonzero(seg == g)
        if len(xs) < 4:
            return None
        pts = np.stack([xs, ys], axis=1).astype(np.float64)
        far = np.linalg.norm(pts - hc, axis=1)
        keep = far >= np.quantile(far, 0.75)
        tips.append(pts[keep].mean(axis=0))
    mid = (tips[0] + tips[1]) / 2
    return [float(mid[0]), float(mid[1])]


def controller_response(out_dir, stems):
    """The motion one unit of OSC_POSE command gives in one step (m for position, rad for
    rotation), measured on the recorded demonstrations: the median ratio of the end effector's
    achieved change from a step to the next to the command, over the steps whose command is
    clearly non-zero and where the arm moved (not blocked by an object or the bin). The
    controller is isotropic (one stiffness for all axes), so one gain for position and one for
    rotation, pooled over the axes."""
    from robosuite.utils import transform_utils as T

    position, rotation = [], []
    for stem in stems:
        with h5py.File(os.path.join(out_dir, stem + ".hdf5"), "r") as f:
            for name in f["data"]:
                demo = f["data"][name]
                pos = np.array(demo["obs/robot0_eef_pos"])
                quat = np.array(demo["obs/robot0_eef_quat"])
                act = np.array(demo["actions"])
                for t in range(len(pos) - 1):
                    d = pos[t + 1] - pos[t]
                    r = T.quat2axisangle(T.quat_multiply(quat[t + 1], T.quat_inverse(quat[t])))
                    for k in range(3):
                        if abs(act[t, k]) > 0.2 and d[k] / act[t, k] > 0.002:
                            position.append(d[k] / act[t, k])
                        if abs(act[t, 3 + k]) > 0.05 and r[k] / act[t, 3 + k] > 0.01:
                            rotation.append(r[k] / act[t, 3 + k])
    gain = float(np.median(position)) if position else 0.0125
    turn = float(np.median(rotation)) if rotation else 0.1
    return [round(gain, 6)] * 3 + [round(turn, 6)] * 3


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--tasks", default=",".join(scene.OBJECTS))
    parser.add_argument("--demos", type=int, default=4)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=400)
    parser.add_argument("--mask-demos", type=int, default=1, help="demos per task rendered with the segmentation mask")
    args = parser.parse_args()
    objects = [o.strip() for o in args.tasks.split(",") if o.strip()]
    for obj in objects:
        if obj not in scene.OBJECTS:
            parser.error(f"unknown task object {obj!r} (known: {', '.join(scene.OBJECTS)})")
    os.makedirs(args.out, exist_ok=True)
    started = time.time()
    ground_truth, scripted = {}, {}
    for k, obj in enumerate(objects):
        raw_dir = os.path.join(args.out, "raw", scene.file_stem(obj))
        t0 = time.time()
        attempts, successes = collect(obj, args.demos, args.seed * 1000 + k, args.max_steps, raw_dir)
        t1 = time.time()
        stem = scene.file_stem(obj)
        gt = {}
        n = render(
            obj, os.path.join(raw_dir, "demo.hdf5"), os.path.join(args.out, stem + ".hdf5"), args.size, gt, args.mask_demos
        )
        ground_truth[stem] = gt
        scripted[scene.task_of(obj)] = {"attempts": attempts, "successes": successes, "demos": n}
        print(
            f"record: {scene.task_of(obj)}: {successes}/{attempts} scripted demonstrations succeeded "
            f"({t1 - t0:.0f} s), {n} rendered ({time.time() - t1:.0f} s)",
            flush=True,
        )
    with open(os.path.join(args.out, "ground_truth.json"), "w") as f:
        json.dump(ground_truth, f)
    sim = {
        "simulator": "robosuite",
        "python": sys.executable,
        "response": controller_response(args.out, [scene.file_stem(o) for o in objects]),
        "env": "PickPlaceOne",
        "tasks": [scene.task_of(o) for o in objects],
        "size": args.size,
        "control_freq": scene.CONTROL_FREQ,
        "max_steps": args.max_steps,
        "seed": args.seed,
        "scripted": scripted,
        "seconds": round(time.time() - started, 1),
    }
    with open(os.path.join(args.out, "sim.json"), "w") as f:
        json.dump(sim, f, indent=2)
        f.write("\n")


if __name__ == "__main__":
    main()
