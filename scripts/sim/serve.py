"""The robosuite scene as tracekit's closed-loop environment, over a pipe.

    .venv-sim/bin/python scripts/sim/serve.py RECORDINGS

`tracekit train --closed-loop RECORDINGS` starts this (RECORDINGS/sim.json says which scene)
and speaks a line protocol on its stdin and stdout; anything else the simulator prints goes to
stderr. Requests are JSON lines, each answered by one JSON line, {"ok": false, "error": ...}
on failure:

    {"op": "reset", "task": "put the can in its bin", "scene": 3, "budget": 400}
                        -> {"ok": true}      (budget: steps before the episode is done; null:
                                              sim.json's max_steps)
    {"op": "observe"}   -> {"ok": true, "state": [8 floats], "width": W, "height": H}
                           followed by W*H*3 bytes of the third view, then W*H*3 of the wrist
                           camera (RGB, rows as robosuite stores them: upside down)
    {"op": "step", "action": [7 floats]}  -> {"ok": true, "done": b, "success": b}
    {"op": "oracle", "task": ..., "scene": 3}  -> {"ok": true, "success": b}
    {"op": "quit"}

Scenes: scene N of a task is robosuite's random initial state drawn from seed
ROLLOUT_SEED_BASE + N (disjoint from the seeds record.py draws demonstrations from). The state
is tracekit's: end-effector position and xyzw quaternion (robot0_eef_pos, robot0_eef_quat) and
the gripper closure 1 - finger width / 0.08 m. An action is tracekit's delta pose (the
end-effector motion to the next step, in the world frame, rotation as a rotation vector) and
gripper command (the closure of the next step, 0 open .. 1 closed); scene.ActionInterface
turns it into a command of robosuite's OSC_POSE controller. An
episode is done on robosuite's `_check_success` or after its budget of steps.
"""

import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

# The protocol owns the real stdout; everything else printed goes to stderr.
_protocol = os.fdopen(os.dup(1), "wb")
os.dup2(2, 1)
sys.stdout = sys.stderr

import logging  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scene  # noqa: E402

logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

ROLLOUT_SEED_BASE = 1_000_000


def reply(obj, payload=b""):
    _protocol.write(json.dumps(obj).encode() + b"\n")
    if payload:
        _protocol.write(payload)
    _protocol.flush()


class Server:
    def __init__(self, recordings):
        with open(os.path.join(recordings, "sim.json")) as f:
            self.sim = json.load(f)
        self.size = int(self.sim["size"])
        self.max_steps = int(self.sim["max_steps"])
        self.response = np.array(self.sim["response"], dtype=np.float64)
        self.envs = {}
        self.env = None
        self.steps = 0

    def env_for(self, task):
        obj = scene.object_of(task)
        if obj not in self.envs:
            # Cameras render only when observed, not on every step.
            self.envs[obj] = scene.make_env(obj, cameras=False, offscreen=True)
        return obj, self.envs[obj]

    def reset(self, task, scene_number, budget=None):
        obj, env = self.env_for(task)
        self.budget = int(budget) if budget is not None else self.max_steps
        scene.reseed(env, ROLLOUT_SEED_BASE + int(scene_number))
        env.reset()
        scene.fast_rendering(env)
        self.env, self.obj, self.steps = env, obj, 0
        self.actions = scene.ActionInterface(env, self.response)
        return env

    def observe(self):
        env = self.env
        obs = env._get_observations(force_update=True)
        state = list(np.array(obs["robot0_eef_pos"], dtype=np.float64)) + list(
            np.array(obs["robot0_eef_quat"], dtype=np.float64)
        )
        state.append(scene.closure(env))
        third = scene.render(env, scene.THIRD_VIEW, self.size)
        wrist = scene.render(env, scene.WRIST, self.size)
        reply(
            {"ok": True, "state": [float(v) for v in state], "width": self.size, "height": self.size},
            third.tobytes() + wrist.tobytes(),
        )

    def step(self, action):
        self.env.step(self.actions.command(action))
        self.steps += 1
        success = bool(self.env._check_success())
        return {"ok": True, "done": success or self.steps >= self.budget, "success": success}

    def oracle(self, task, scene_number):
        env = self.reset(task, scene_number)
        demonstrator = scene.Demonstrator(env, self.obj)
        for _ in range(self.max_steps):
            env.step(demonstrator.act())
            if env._check_success():
                return True
        return False


def main():
    if len(sys.argv) != 2:
        print("usage: serve.py RECORDINGS", file=sys.stderr)
        sys.exit(2)
    server = Server(sys.argv[1])
    for line in sys.stdin.buffer:
        try:
            request = json.loads(line)
            op = request.get("op")
            if op == "reset":
                server.reset(request["task"], request["scene"], request.get("budget"))
                reply({"ok": True})
            elif op == "observe":
                if server.env is None:
                    raise ValueError("observe before reset")
                server.observe()
            elif op == "step":
                if server.env is None:
                    raise ValueError("step before reset")
                reply(server.step(request["action"]))
            elif op == "oracle":
                reply({"ok": True, "success": server.oracle(request["task"], request["scene"])})
            elif op == "quit":
                break
            else:
                raise ValueError(f"unknown op {op!r}")
        except Exception as e:  # the client reports it with the request
            reply({"ok": False, "error": f"{type(e).__name__}: {e}"})


if __name__ == "__main__":
    main()
