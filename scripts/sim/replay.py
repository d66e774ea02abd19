"""Replay recorded demonstrations through tracekit's action interface, open loop.

    .venv-sim/bin/python scripts/sim/replay.py RECORDINGS [--demos N]

A check of the closed loop's action interface (scene.ActionInterface, what serve.py applies
to a policy's actions): each demo of RECORDINGS (a record.py output) is reset to its model
and first MuJoCo state, and its actions as tracekit's convert computes them from the
observations (the end effector's motion to the next step in the world frame, the rotation
as a rotation vector, the next step's gripper closure) are applied one by one, then the last
motion for 20 more steps (a lagging controller ends a little short of the recorded end).
Success is robosuite's `_check_success`. Open loop, errors of the controller accumulate with
nothing to correct them, so a replay can miss a grasp that the recording made: the rate says
whether the interface is right, not what a policy will reach. Prints one JSON line per task
and one with the totals.
"""

import argparse
import glob
import json
import logging
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import h5py  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scene  # noqa: E402

logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
from robosuite.utils import transform_utils as T  # noqa: E402


def tracekit_actions(demo):
    """The actions convert computes from a demo's observations (no-op steps kept)."""
    pos = np.array(demo["obs/robot0_eef_pos"])
    quat = np.array(demo["obs/robot0_eef_quat"])
    q = np.array(demo["obs/robot0_gripper_qpos"])
    closure = np.clip(1.0 - (q[:, 0] - q[:, 1]) / 0.08, 0.0, 1.0)
    actions = []
    for t in range(len(pos) - 1):
        rotation = T.quat2axisangle(T.quat_multiply(quat[t + 1], T.quat_inverse(quat[t])))
        actions.append(np.concatenate([pos[t + 1] - pos[t], rotation, [closure[t + 1]]]))
    return actions


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("recordings")
    parser.add_argument("--demos", type=int, default=0, help="demos per task (0: all)")
    args = parser.parse_args()
    with open(os.path.join(args.recordings, "sim.json")) as f:
        response = json.load(f)["response"]
    total = replayed = 0
    for path in sorted(glob.glob(os.path.join(args.recordings, "*_demo.hdf5"))):
        stem = os.path.basename(path)[: -len(".hdf5")]
        obj = next(o for o in scene.OBJECTS if scene.file_stem(o) == stem)
        env = scene.make_env(obj, cameras=False)
        env.reset()
        successes = runs = 0
        with h5py.File(path, "r") as f:
            names = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
            for name in names[: args.demos or None]:
                demo = f["data"][name]
                env.reset_from_xml_string(demo.attrs["model_file"])
                env.sim.reset()
                env.sim.set_state_from_flattened(np.array(demo["states"][0]))
                env.sim.forward()
                interface = scene.ActionInterface(env, response)
                actions = tracekit_actions(demo)
                success = False
                for action in actions + [actions[-1]] * 20:
                    env.step(interface.command(action))
                    if env._check_success():
                        success = True
                        break
                runs += 1
                successes += success
        env.close()
        print(json.dumps({"task": scene.task_of(obj), "replayed": successes, "demos": runs}), flush=True)
        total += runs
        replayed += successes
    print(json.dumps({"replayed": replayed, "demos": total}))


if __name__ == "__main__":
    main()
