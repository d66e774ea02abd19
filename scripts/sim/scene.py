"""The robosuite scene of tracekit's simulator benchmark, shared by record.py and serve.py.

robosuite's PickPlace with all four objects in the left bin (can, milk, bread, cereal) and one
task per object: "put the can in its bin", ... . `PickPlaceOne` is PickPlace with a target:
success is robosuite's own `_check_success` bookkeeping (`objects_in_bins`, the object inside
its bin and the gripper away from it) for the target object alone.

The scripted demonstrator moves the end effector through waypoints (above the object, down,
close, up, over the target bin, down, open, up) with robosuite's default Panda controller
(OSC_POSE, delta input in the base frame, output_max 0.05 m and 0.5 rad per unit command).
"""

import numpy as np
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.pick_place import PickPlace
from robosuite.utils import transform_utils as T

OBJECTS = ("can", "milk", "bread", "cereal")
# robosuite's index of each object (PickPlace.object_to_id).
OBJECT_ID = {"milk": 0, "bread": 1, "cereal": 2, "can": 3}
THIRD_VIEW = "agentview"
WRIST = "robot0_eye_in_hand"
CONTROL_FREQ = 20
# Initial yaw of the objects (radians about z), sampled uniformly in this range: about a
# quarter turn, so that the cereal box's narrow side faces the open fingers give or take 20 deg
# (robosuite's default, any yaw, makes the scripted grasp swing the wrist by up to 90 deg).
YAW_RANGE = (np.pi / 2 - 0.35, np.pi / 2 + 0.35)
# Heights (m, world) of the waypoints.
HOVER_Z = 1.05
PLACE_Z = 1.0
# How far below an object's top the end effector grasps (m).
GRASP_BELOW_TOP = {"can": 0.03, "milk": 0.04, "bread": 0.025, "cereal": 0.05}
# Largest end-effector motion per step the demonstrator asks for (m).
MAX_STEP = 0.025


def task_of(obj):
    return f"put the {obj} in its bin"


def object_of(task):
    for obj in OBJECTS:
        if task == task_of(obj):
            return obj
    raise ValueError(f"unknown task {task!r} (expected one of {[task_of(o) for o in OBJECTS]})")


def file_stem(obj):
    """The HDF5 file name of a task's demonstrations: tracekit reads the task from it."""
    return task_of(obj).replace(" ", "_") + "_demo"


class PickPlaceOne(PickPlace):
    """PickPlace with all four objects; success when `target` is in its bin."""

    def __init__(self, target="can", **kwargs):
        self.target = target
        super().__init__(single_object_mode=0, z_rotation=YAW_RANGE, **kwargs)

    def _check_success(self):
        super()._check_success()
        return bool(self.objects_in_bins[OBJECT_ID[self.target]])


def make_env(target, cameras=True, size=128, seed=None, segmentation=False, offscreen=False):
    """A PickPlaceOne environment; `cameras` renders the third view and the wrist camera into
    every step's observations, `offscreen` only makes the renderer (for `render`)."""
    kwargs = {}
    if cameras:
        kwargs.update(
            has_offscreen_renderer=True,
            use_camera_obs=True,
            camera_names=[THIRD_VIEW, WRIST],
            camera_heights=size,
            camera_widths=size,
        )
        if segmentation:
            kwargs["camera_segmentations"] = ["element", None]
    else:
        kwargs.update(has_offscreen_renderer=offscreen, use_camera_obs=False)
    env = PickPlaceOne(
        target=target,
        robots="Panda",
        controller_configs=load_composite_controller_config(controller="BASIC", robot="Panda"),
        has_renderer=False,
        control_freq=CONTROL_FREQ,
        horizon=10_000,
        ignore_done=True,
        hard_reset=False,
        reward_shaping=False,
        seed=seed,
        **kwargs,
    )
    return env


def reseed(env, seed):
    """Draw the next reset's initial state (object placement, joint noise) from `seed`."""
    rng = np.random.default_rng(seed)
    env.rng = rng
    stack = [env.placement_initializer]
    while stack:
        sampler = stack.pop()
        sampler.rng = rng
        stack.extend(getattr(sampler, "samplers", {}).values())


def fast_rendering(env):
    """Render about three times faster on a CPU (llvmpipe): no reflections off the table and
    no multisample anti-aliasing. The model is rebuilt on every reset from XML, so call this
    after each one."""
    env.sim.model.mat_reflectance[:] = 0.0
    env.sim.model.vis.quality.offsamples = 0


# Closure change (0..1) a gripper command must ask for before the fingers move.
GRIP_DEADBAND = 0.02


def closure(env):
    """The gripper closure as tracekit's state holds it: 1 - finger width / 0.08 m."""
    q = np.array(env.sim.data.qpos[env.robots[0]._ref_gripper_joint_pos_indexes["right"]])
    return float(np.clip(1.0 - (q[0] - q[1]) / 0.08, 0.0, 1.0))


class ActionInterface:
    """tracekit's action (delta pose to the next step in the world frame, rotation as a
    rotation vector; the next step's gripper closure) as a command of robosuite's OSC_POSE
    controller: the motion divided by the controller's response (sim.json `response`), and
    the gripper closed when asked to close further than it is, opened when asked to open
    further, else left as it was (fingers stop on a grasped object: a held can keeps the
    closure at 0.375, so a fixed threshold would never say "open" in time)."""

    def __init__(self, env, response):
        self.env = env
        self.response = np.asarray(response, dtype=np.float64)
        self.grip = -1.0

    def command(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (7,) or not np.all(np.isfinite(a)):
            raise ValueError(f"an action is 7 finite numbers, got {list(action)!r}")
        now = closure(self.env)
        if a[6] > now + GRIP_DEADBAND:
            self.grip = 1.0
        elif a[6] < now - GRIP_DEADBAND:
            self.grip = -1.0
        return np.concatenate([np.clip(a[:6] / self.response, -1.0, 1.0), [self.grip]])


def render(env, camera, size):
    """One camera's RGB image as robosuite stores it in observations (OpenGL rows, upside
    down), uint8 (size, size, 3)."""
    return np.ascontiguousarray(env.sim.render(camera_name=camera, width=size, height=size, depth=False), dtype=np.uint8)


def eef(env):
    """The end effector's world position and xyzw quaternion."""
    robot = env.robots[0]
    site = robot.eef_site_id["right"]
    pos = np.array(env.sim.data.site_xpos[site])
    quat = T.mat2quat(np.array(env.sim.data.site_xmat[site]).reshape(3, 3))
    return pos, quat


def object_position(env, obj):
    body = env.obj_body_id[env.obj_names[OBJECT_ID[obj]]]
    return np.array(env.sim.data.body_xpos[body])


def object_vertices(env, obj):
    """The object's collision mesh now, in world coordinates (N x 3)."""
    m, d = env.sim.model, env.sim.data
    body = env.obj_body_id[env.obj_names[OBJECT_ID[obj]]]
    parts = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != body or m.geom_contype[g] == 0 or m.geom_dataid[g] < 0:
            continue
        mesh = m.geom_dataid[g]
        start = m.mesh_vertadr[mesh]
        verts = m.mesh_vert[start : start + m.mesh_vertnum[mesh]]
        parts.append(verts @ np.array(d.geom_xmat[g]).reshape(3, 3).T + d.geom_xpos[g])
    if not parts:
        raise RuntimeError(f"object {obj} has no collision mesh")
    return np.concatenate(parts)


def object_top(env, obj):
    """The highest point of the object now (world z). robosuite's `top_offset` is not the
    mesh's extent for every object (the cereal box's is 3 cm short)."""
    return float(object_vertices(env, obj)[:, 2].max())


def narrow_axis_angle(env, obj):
    """The direction (radians about z) of the object's narrowest horizontal extent: the
    smallest principal axis of its mesh's footprint (MuJoCo re-orients mesh geoms to their
    inertia frame, so the body's yaw does not say which side is narrow)."""
    xy = object_vertices(env, obj)[:, :2]
    xy = xy - xy.mean(axis=0)
    values, vectors = np.linalg.eigh(xy.T @ xy)
    v = vectors[:, int(np.argmin(values))]
    return float(np.arctan2(v[1], v[0]))


def bin_centre(env, obj):
    return np.array(env.target_bin_placements[OBJECT_ID[obj]])


def finger_axis_angle(env):
    """The direction (radians about z) along which the two fingers close."""
    m = env.sim.model
    a = env.sim.data.body_xpos[m.body_name2id("gripper0_right_leftfinger")]
    b = env.sim.data.body_xpos[m.body_name2id("gripper0_right_rightfinger")]
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def command(env, goal_pos, goal_quat, grip):
    """One controller command towards a goal pose: P-control, clipped to the input range."""
    pos, quat = eef(env)
    dp = np.clip((goal_pos - pos) / 0.05 * 1.5, -1.0, 1.0)
    rot = T.quat2axisangle(T.quat_multiply(goal_quat, T.quat_inverse(quat)))
    dr = np.clip(rot / 0.5 * 1.5, -0.3, 0.3)
    return np.concatenate([dp, dr, [grip]])


class Demonstrator:
    """The scripted pick-and-place plan of one episode, as a per-step policy."""

    def __init__(self, env, obj):
        self.env = env
        self.obj = obj
        _, self.down = eef(env)
        self.goal = bin_centre(env, obj)
        self.replan()
        self.stage = 0
        self.in_stage = 0

    def replan(self):
        """The waypoints from the object's pose now (objects settle, tip over or get pushed
        until the grasp closes)."""
        env, obj, down, goal = self.env, self.obj, self.down, self.goal
        opos = object_position(env, obj)
        # Turn about z so the fingers close across the object's narrow side (modulo a half
        # turn; the milk carton is square, modulo a quarter turn; the can is round).
        turn = narrow_axis_angle(env, obj) - finger_axis_angle(env)
        period = {"can": None, "milk": np.pi / 2, "bread": np.pi, "cereal": np.pi}[obj]
        yaw = 0.0 if period is None else (turn + period / 2) % period - period / 2
        self.grasp_quat = T.quat_multiply(T.axisangle2quat(np.array([0.0, 0.0, yaw])), down)
        grasp_z = object_top(env, obj) - GRASP_BELOW_TOP[obj]
        # (position, quaternion, gripper, steps at least, tolerance m, steps at most)
        self.plan = [
            (np.array([opos[0], opos[1], HOVER_Z]), self.grasp_quat, -1.0, 0, 0.01, 80),
            (np.array([opos[0], opos[1], grasp_z]), self.grasp_quat, -1.0, 0, 0.006, 50),
            (np.array([opos[0], opos[1], grasp_z]), self.grasp_quat, 1.0, 10, 1.0, 10),
            (np.array([opos[0], opos[1], HOVER_Z + 0.05]), self.grasp_quat, 1.0, 0, 0.03, 60),
            (np.array([goal[0], goal[1], HOVER_Z + 0.05]), self.grasp_quat, 1.0, 0, 0.03, 80),
            (np.array([goal[0], goal[1], PLACE_Z]), self.grasp_quat, 1.0, 0, 0.03, 40),
            (np.array([goal[0], goal[1], PLACE_Z]), self.grasp_quat, -1.0, 8, 1.0, 8),
            (np.array([goal[0], goal[1], HOVER_Z + 0.1]), self.down, -1.0, 0, 0.02, 60),
        ]

    def done(self):
        return self.stage >= len(self.plan)

    def act(self):
        pos, _ = eef(self.env)
        if self.stage < 2:
            self.replan()
        while not self.done():
            goal, quat, grip, min_steps, tol, max_steps = self.plan[self.stage]
            reached = self.in_stage >= min_steps and np.linalg.norm(goal - pos) < tol
            if reached or self.in_stage >= max_steps:
                self.stage += 1
                self.in_stage = 0
                continue
            break
        if self.done():
            goal, quat, grip = self.plan[-1][:3]
        # A moving target at most MAX_STEP ahead keeps the motion smooth.
        step = goal - pos
        n = np.linalg.norm(step)
        if n > MAX_STEP:
            step = step * (MAX_STEP / n)
        self.in_stage += 1
        return command(self.env, pos + step, quat, grip)
