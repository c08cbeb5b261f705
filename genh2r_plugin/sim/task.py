"""GenH2R-Handover-v0: a person hands a procedural object to a Panda (ManiSkill3 task on SAPIEN).

One scene per sub-scene, from ``genh2r_plugin.scenes.make_scene``. The hand and the object are
kinematic and follow the scene's trajectory until the gripper's finger pads have held the object for
0.1 s; the object then becomes a dynamic body. The person stops and waits once the gripper tip comes
within 0.1 m of the object (the reactive human). Outcomes follow HandoverSim (``sim/rules.py``).

Timing: a control step is 0.13 s (HandoverSim's action repeat) and T_max = 13 s (100 steps). Physics
runs at 200 Hz (26 sub-steps a control step): ManiSkill's own pick tasks hold grasps at 100 Hz; twice
that keeps grasps of 3 cm objects and contacts with the moving kinematic hand stable, for a third
more time per step than 100 Hz (see scripts/bench_sim.py). The rules are checked every 4 sub-steps
(20 ms), which resolves both 0.1 s windows.

Only the CPU physics backend can switch a body from kinematic to dynamic mid-episode; the code is in
ManiSkill's batched style (per-env tensors, ``env_idx``) and loops over sub-scenes where PhysX needs it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Actor
from mani_skill.utils.structs.types import SimConfig

from ..constants import CONTROL_DT, ENV_ID
from ..geometry import matrix_to_quat, pose_from_pq, quat_multiply, quat_rotate, transform_points
from ..scenes import SceneSpec, check_split, make_scene
from ..scenes.hand import hand_mesh, hand_primitives
from ..scenes.objects.library import object_mesh, object_spec
from ..scenes.objects.user_meshes import load_mesh_folder
from ..scenes.trajectories import TABLE_HEIGHT, object_pose_at, object_poses_at
from . import camera as cam
from .agent import CONTROL_MODE, READY_QPOS, ROBOT_BASE_POSITION, ROBOT_BASE_QUAT
from .assets import finger_mesh, mesh_files
from .rules import GOAL_CENTER, HandoverRules, Outcome, Reading

SIM_FREQ = 200
SUBSTEPS = 26  # SIM_FREQ * CONTROL_DT
COLLECT_EVERY = 10  # scene rebuilds between full garbage collections (HandoverEnv._clear)
CHECK_EVERY = 4  # rules and the reactive stop are checked at 50 Hz (every 20 ms)
MAX_EPISODE_STEPS = 100  # 13 s
STOP_DISTANCE = 0.1
TABLE_CENTER = (0.61, 0.28)
TABLE_HALF_SIZE = (0.6, 0.45, 0.02)
TABLE_BOX_CENTER = (*TABLE_CENTER, TABLE_HEIGHT - TABLE_HALF_SIZE[2])  # its top at TABLE_HEIGHT
NUM_FUTURE_POSES = 3
HAND_OBJECT_NO_COLLIDE_BIT = 29


def _pose_to_sapien(pose: np.ndarray) -> sapien.Pose:
    return sapien.Pose(p=pose[:3, 3].astype(np.float32), q=matrix_to_quat(pose[:3, :3]).astype(np.float32))


def _sapien_to_matrix(pose: sapien.Pose) -> np.ndarray:
    return pose_from_pq(np.asarray(pose.p, np.float64), np.asarray(pose.q, np.float64))


@register_env(ENV_ID, max_episode_steps=MAX_EPISODE_STEPS)
class HandoverEnv(BaseEnv):
    """Human-to-robot handover with a procedural object and hand (GenH2R-Sim, HandoverSim rules).

    Args:
        split: scene split (``genh2r_plugin.scenes.SPLITS``).
        scene_indices: the scenes reset cycles through (default: the whole split, in order).
        camera: ``"raycast"`` (Open3D, no GPU) or ``"sapien"`` (rendered wrist camera).
        num_points: points in the observed cloud.
        camera_size: wrist camera width = height, pixels.
        object_source: a folder of the user's meshes (OBJ/GLB/STL/PLY) to use instead of the
            procedural objects; unusable files are skipped with a logged reason.
    """

    SUPPORTED_ROBOTS = ["genh2r_panda"]
    SUPPORTED_OBS_MODES = (
        "state_dict",
        "none",
    )  # the point cloud is (N, 5): it does not flatten into "state"
    agent: Any

    def __init__(
        self,
        *args,
        split: str = "t0_test",
        scene_indices: list[int] | None = None,
        camera: str = "raycast",
        num_points: int = 1024,
        camera_size: int = 128,
        object_source: str | None = None,
        robot_uids: str = "genh2r_panda",
        control_mode: str = CONTROL_MODE,
        **kwargs,
    ):
        info = check_split(split)
        if camera not in cam.CAMERA_BACKENDS:
            raise ValueError(
                f"camera={camera!r} is not a camera backend; allowed: {list(cam.CAMERA_BACKENDS)}"
            )
        if not (isinstance(num_points, int) and 1 <= num_points <= 65536):
            raise ValueError(f"num_points={num_points!r} out of range; allowed: 1..65536")
        if not (isinstance(camera_size, int) and 16 <= camera_size <= 1024):
            raise ValueError(f"camera_size={camera_size!r} out of range; allowed: 16..1024")
        self.split = split
        self.scene_indices = (
            list(range(info.size)) if scene_indices is None else [int(i) for i in scene_indices]
        )
        for i in self.scene_indices:
            check_split(split, i)
        self.object_source = None if object_source is None else str(object_source)
        if self.object_source is not None:
            load_mesh_folder(self.object_source)  # fails here, before any simulation, if nothing loads
        self.camera_backend = camera
        self.num_points = num_points
        self.camera_size = camera_size
        self._cursor = 0
        self.scene_specs: list[SceneSpec] = []
        if kwargs.get("sim_backend", "auto") not in ("auto", "cpu", "physx_cpu"):
            raise ValueError(
                "GenH2R-Handover-v0 needs sim_backend='cpu': releasing the object into physics "
                "switches a body from kinematic to dynamic, which PhysX supports on the CPU only"
            )
        kwargs["sim_backend"] = "cpu"
        if camera == "raycast" and kwargs.get("render_mode") is None:
            # nothing is rendered: no renderer, which makes each per-episode scene rebuild ~3x cheaper
            kwargs.setdefault("render_backend", "none")
        self._clears = 0  # scene rebuilds so far (_clear); the first happens inside BaseEnv.__init__
        super().__init__(*args, robot_uids=robot_uids, control_mode=control_mode, **kwargs)
        # HandoverSim's 0.13 s control step is not a whole number of Hz: set the step count directly.
        self._control_freq = 1.0 / CONTROL_DT
        self._sim_steps_per_control = SUBSTEPS

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        # control_freq is replaced by the 0.13 s step in __init__; ManiSkill only needs a divisor here.
        return SimConfig(sim_freq=SIM_FREQ, control_freq=SIM_FREQ)

    @property
    def _default_sensor_configs(self):
        return []  # the wrist camera is the robot's own sensor (agent.sensor_configs)

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[1.75, 0.25, 1.55], target=[0.6, -0.2, 1.15])
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1.0, near=0.01, far=10)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=ROBOT_BASE_POSITION, q=ROBOT_BASE_QUAT))
        # The wrist camera is rendered only for the SAPIEN backend (ray casting needs just its link pose).
        self.agent.wrist_camera_enabled = self.camera_backend == "sapien"
        self.agent.wrist_camera_size = self.camera_size

    def step(self, action):
        """Reject non-finite or mis-shaped actions before they reach the physics; out-of-bounds values are
        clipped by the controller (translation per axis to +-0.06 m, rotation by norm to pi/6)."""
        if action is not None and not isinstance(action, dict):
            arr = action.detach().cpu().numpy() if isinstance(action, torch.Tensor) else np.asarray(action)
            expected = {(7,), (self.num_envs, 7)}
            if arr.shape not in expected:
                raise ValueError(
                    f"action has shape {arr.shape}; expected one of {sorted(expected)} "
                    "([dx, dy, dz, rx, ry, rz, gripper] in the end-effector frame)"
                )
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"action must be finite (no NaN or inf); got {arr.tolist()}")
            # each env's first close command (gripper target below half open): when the policy tried to grasp
            first = np.isnan(self._close_time) & (arr.reshape(-1, 7)[:, 6] < 0)
            self._close_time[first] = self._sim_t[first]
        return super().step(action)

    # ------------------------------------------------------------------ scene loading
    def _choose_scenes(self, seed, options: dict) -> list[int]:
        if "scene_index" in options:
            idx = options["scene_index"]
            idx = [int(idx)] * self.num_envs if np.isscalar(idx) else [int(i) for i in idx]
        elif seed is not None:
            base = int(np.atleast_1d(seed)[0])
            idx = [self.scene_indices[(base + i) % len(self.scene_indices)] for i in range(self.num_envs)]
        else:
            idx = [
                self.scene_indices[(self._cursor + i) % len(self.scene_indices)] for i in range(self.num_envs)
            ]
            self._cursor += self.num_envs
        for i in idx:
            check_split(self.split, i)
        return idx

    def reset(self, seed=None, options=None):
        options = dict(options or {})
        indices = self._choose_scenes(seed, options)
        self.scene_specs = [make_scene(self.split, i, self.object_source) for i in indices]
        # A fresh PhysX scene every episode: reusing one carries solver and contact state from the last
        # episode into the next, so the same scene and actions could give another episode (measured: two
        # identical DART episodes diverged after 39 steps). Costs one scene build per reset.
        options["reconfigure"] = True
        return super().reset(seed=seed, options=options)

    def _clear(self):
        """ManiSkill 3.0.1's ``_clear`` (run before every scene rebuild), with its full garbage collection
        only every ``COLLECT_EVERY`` rebuilds when nothing is rendered. ManiSkill collects to free GPU render
        memory; with no renderer it was about half of a reset (0.27-0.30 -> 0.15 s, t0_test). Never
        collecting let the old scenes' reference cycles pile up (resident memory +14 % over 1,000 resets)."""
        self._clears += 1
        if self._render_device is not None or self._clears % COLLECT_EVERY == 0:
            return super()._clear()
        self._close_viewer()
        self.agent = None
        self._sensors = dict()
        self._human_render_cameras = dict()
        self.scene = None
        self._hidden_objects = []

    def _load_scene(self, options: dict):
        builder = self.scene.create_actor_builder()
        builder.add_box_collision(half_size=TABLE_HALF_SIZE)
        builder.add_box_visual(
            half_size=TABLE_HALF_SIZE, material=sapien.render.RenderMaterial(base_color=[0.55, 0.42, 0.3, 1])
        )
        builder.initial_pose = sapien.Pose(p=list(TABLE_BOX_CENTER))
        self.table = builder.build_static(name="table")
        floor = self.scene.create_actor_builder()
        floor.add_box_visual(
            half_size=(3, 3, 0.01), material=sapien.render.RenderMaterial(base_color=[0.8, 0.8, 0.78, 1])
        )
        floor.initial_pose = sapien.Pose(p=[0.6, 0, -0.01])
        self.floor = floor.build_static(name="floor")  # visual only: nothing rests on the floor
        stand = self.scene.create_actor_builder()
        stand.add_box_visual(
            half_size=(0.12, 0.12, ROBOT_BASE_POSITION[2] / 2),
            material=sapien.render.RenderMaterial(base_color=[0.35, 0.35, 0.38, 1]),
        )
        stand.initial_pose = sapien.Pose(p=[*ROBOT_BASE_POSITION[:2], ROBOT_BASE_POSITION[2] / 2])
        self.robot_stand = stand.build_static(name="robot_stand")

        objects, hands = [], []
        self._object_surface: list[np.ndarray] = []
        self._hand_in_object: list[tuple[np.ndarray, np.ndarray]] = []
        self._raycams: list[cam.RaycastCamera] = []
        for i, spec in enumerate(self.scene_specs):
            obj = object_spec(spec.object_id)
            mesh = object_mesh(spec.object_id)
            visual, parts = mesh_files(mesh, obj.convex)
            material = sapien.pysapien.physx.PhysxMaterial(obj.static_friction, obj.dynamic_friction, 0.0)
            b = self.scene.create_actor_builder()
            for part in parts:
                b.add_convex_collision_from_file(part, material=material, density=obj.density)
            b.add_visual_from_file(
                visual, material=sapien.render.RenderMaterial(base_color=[0.2, 0.5, 0.9, 1])
            )
            b.set_scene_idxs([i])
            b.initial_pose = _pose_to_sapien(object_pose_at(spec.trajectory, 0.0))
            objects.append(b.build_kinematic(name=f"object-{i}"))

            hb = self.scene.create_actor_builder()
            skin = sapien.render.RenderMaterial(base_color=[0.95, 0.75, 0.6, 1])
            for kind, size, pose in hand_primitives(spec.hand):
                sp = _pose_to_sapien(pose)
                if kind == "box":
                    hb.add_box_collision(sp, half_size=size)
                    hb.add_box_visual(sp, half_size=size, material=skin)
                else:
                    hb.add_capsule_collision(sp, radius=size[0], half_length=size[1])
                    hb.add_capsule_visual(sp, radius=size[0], half_length=size[1], material=skin)
            hb.set_scene_idxs([i])
            hb.initial_pose = _pose_to_sapien(object_pose_at(spec.trajectory, 0.0) @ spec.hand.T_obj_hand)
            hands.append(hb.build_kinematic(name=f"hand-{i}"))

            self._object_surface.append(mesh.sample(256, seed=spec.object_id))
            T = spec.hand.T_obj_hand
            self._hand_in_object.append((T[:3, 3], matrix_to_quat(T[:3, :3])))
            if self.camera_backend == "raycast":
                rc = cam.RaycastCamera(cam.CameraIntrinsics(self.camera_size, self.camera_size, np.pi / 2))
                rc.set_mesh("object", mesh, cam.LABEL_OBJECT)
                rc.set_mesh("hand", hand_mesh(spec.hand), cam.LABEL_HAND)
                rc.set_mesh("left_finger", finger_mesh(), cam.LABEL_NONE)
                rc.set_mesh("right_finger", finger_mesh(), cam.LABEL_NONE)
                self._raycams.append(rc)
        self.object = Actor.merge(objects, name="object")
        self.hand = Actor.merge(hands, name="hand")
        # The person's fingers let go on release: the hand never pushes the object (a shared bit in
        # collision group 2 disables that pair). Robot-hand contacts are untouched.
        self.object.set_collision_group_bit(group=2, bit_idx=HAND_OBJECT_NO_COLLIDE_BIT, bit=1)
        self.hand.set_collision_group_bit(group=2, bit_idx=HAND_OBJECT_NO_COLLIDE_BIT, bit=1)

    def _after_reconfigure(self, options):
        links = self.agent.robot.links_map
        self._tcp = links["panda_hand_tcp"]
        self._fingers = (links["panda_leftfinger"], links["panda_rightfinger"])
        self._camera_link = links["camera_link"]
        self._robot_entities = [
            set(link._objs[i].entity for link in self.agent.robot.links) for i in range(self.num_envs)
        ]
        self._finger_entities = [
            (self._fingers[0]._objs[i].entity, self._fingers[1]._objs[i].entity) for i in range(self.num_envs)
        ]

    # ------------------------------------------------------------------ episode
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            qpos = torch.tensor(READY_QPOS, dtype=torch.float32).repeat(len(env_idx), 1)
            self.agent.reset(qpos)
        n = self.num_envs
        if not hasattr(self, "_human_t") or len(self._human_t) != n:
            self._human_t = np.zeros(n)
            self._sim_t = np.zeros(n)
            self._close_time = np.full(n, np.nan)
            self._stopped = np.zeros(n, bool)
            self._rules = [HandoverRules(TABLE_HEIGHT) for _ in range(n)]
            self._pc_rng = [None] * n
        self._substep = 0
        for i in env_idx.tolist():
            self._human_t[i] = self._sim_t[i] = 0.0
            self._close_time[i] = np.nan
            self._stopped[i] = False
            self._rules[i] = HandoverRules(TABLE_HEIGHT)
            body = self.object._bodies[i]
            if not body.kinematic:  # released last episode: stop it before it is the person's again
                body.set_linear_velocity([0.0, 0.0, 0.0])
                body.set_angular_velocity([0.0, 0.0, 0.0])
            body.kinematic = True
            obj_pose = object_pose_at(self.scene_specs[i].trajectory, 0.0)
            body.entity.set_pose(_pose_to_sapien(obj_pose))
            self.hand._bodies[i].entity.set_pose(
                _pose_to_sapien(obj_pose @ self.scene_specs[i].hand.T_obj_hand)
            )
            spec = self.scene_specs[i]
            self._pc_rng[i] = np.random.default_rng([spec.index, 7919])

    def object_world_pose(self, i: int) -> np.ndarray:
        return _sapien_to_matrix(self.object._objs[i].pose)

    def hand_world_pose(self, i: int) -> np.ndarray:
        return _sapien_to_matrix(self.hand._objs[i].pose)

    def tcp_world_pose(self, i: int) -> np.ndarray:
        return _sapien_to_matrix(self._tcp._objs[i].entity_pose)

    def person_time(self, i: int) -> float:
        """Seconds along sub-scene ``i``'s trajectory the person has come (it stops once stopped)."""
        return float(self._human_t[i])

    def person_stopped(self, i: int) -> bool:
        """Whether the person in sub-scene ``i`` has stopped for the gripper (the reactive rule)."""
        return bool(self._stopped[i])

    def _before_control_step(self):
        # The person's poses for every sub-step of this control step, computed at once (vectorised).
        ticks = np.arange(1, SUBSTEPS + 1) / SIM_FREQ
        self._step_poses = []
        for i, spec in enumerate(self.scene_specs):
            p, q = object_poses_at(spec.trajectory, self._human_t[i] + ticks)
            oh = self._hand_in_object[i]
            self._step_poses.append((p, q, p + quat_rotate(q, oh[0]), quat_multiply(q, oh[1])))
        self._step_tick = np.zeros(self.num_envs, np.int64)

    def _before_simulation_step(self):
        dt = 1.0 / SIM_FREQ
        for i, spec in enumerate(self.scene_specs):
            self._sim_t[i] += dt
            rules = self._rules[i]
            if self._stopped[i] or rules.outcome != Outcome.RUNNING:
                continue  # the person holds still: the kinematic targets stay where they are
            k = self._step_tick[i]
            self._step_tick[i] += 1
            self._human_t[i] = min(self._human_t[i] + dt, spec.trajectory.duration)
            p, q, hp, hq = self._step_poses[i]
            if not rules.released:
                self.object._bodies[i].set_kinematic_target(sapien.Pose(p[k], q[k]))
            self.hand._bodies[i].set_kinematic_target(sapien.Pose(hp[k], hq[k]))

    def _after_simulation_step(self):
        self._substep += 1
        if self._substep % CHECK_EVERY:
            return
        for i in range(self.num_envs):
            rules = self._rules[i]
            if rules.outcome != Outcome.RUNNING:
                continue
            tcp = self.tcp_world_pose(i)[:3, 3]
            obj_pose = self.object_world_pose(i)
            if not self._stopped[i]:
                dist = np.linalg.norm(transform_points(obj_pose, self._object_surface[i]) - tcp, axis=1).min()
                self._stopped[i] = dist <= STOP_DISTANCE
            if rules.update(self._contact_reading(i, tcp, obj_pose)):
                body = self.object._bodies[i]
                body.kinematic = False
                body.set_linear_velocity(np.zeros(3))
                body.set_angular_velocity(np.zeros(3))

    def _contact_reading(self, i: int, tcp: np.ndarray, obj_pose: np.ndarray) -> Reading:
        obj = self.object._objs[i]
        hand = self.hand._objs[i]
        table = self.table._objs[0] if len(self.table._objs) == 1 else self.table._objs[i]
        left, right = self._finger_entities[i]
        robot = self._robot_entities[i]
        force, lf, rf, tab = 0.0, False, False, False
        dt = 1.0 / SIM_FREQ
        for c in self.scene.sub_scenes[i].physx_system.get_contacts():
            a, b = c.bodies[0].entity, c.bodies[1].entity
            imp = sum(np.linalg.norm(p.impulse) for p in c.points)
            if imp <= 0:
                continue
            if (a is hand and b in robot) or (b is hand and a in robot):
                force += imp / dt
            elif a is obj or b is obj:
                other = b if a is obj else a
                lf |= other is left
                rf |= other is right
                tab |= other is table
        return Reading(
            t=float(self._sim_t[i]),
            robot_hand_force=force,
            left_finger_contact=lf,
            right_finger_contact=rf,
            object_table_contact=tab,
            object_z=float(obj_pose[2, 3]),
            ee_position=tcp,
        )

    # ------------------------------------------------------------------ outputs
    def evaluate(self) -> dict:
        n = self.num_envs
        outcome = torch.tensor([int(r.outcome) for r in self._rules], dtype=torch.int32)
        info = dict(
            success=outcome == Outcome.SUCCESS,
            fail=(outcome == Outcome.HAND_CONTACT) | (outcome == Outcome.DROP),
            hand_contact=outcome == Outcome.HAND_CONTACT,
            drop=outcome == Outcome.DROP,
            timeout=torch.tensor(
                [
                    self._sim_t[i] >= MAX_EPISODE_STEPS * CONTROL_DT - 1e-6
                    and self._rules[i].outcome in (Outcome.RUNNING, Outcome.TIMEOUT)
                    for i in range(n)
                ]
            ),
            outcome=outcome,
            outcome_time=torch.tensor([r.outcome_time for r in self._rules], dtype=torch.float32),
            released=torch.tensor([r.released for r in self._rules]),
            release_time=torch.tensor([r.release_time for r in self._rules], dtype=torch.float32),
            close_time=torch.tensor(self._close_time, dtype=torch.float32),
            human_stopped=torch.tensor(self._stopped.copy()),
            elapsed_time=torch.tensor(self._sim_t.copy(), dtype=torch.float32),
        )
        # Privileged state for the experts (never part of the policy's observation).
        info["object_pose"] = torch.stack(
            [torch.from_numpy(self.object_world_pose(i)) for i in range(n)]
        ).float()
        info["hand_pose"] = torch.stack([torch.from_numpy(self.hand_world_pose(i)) for i in range(n)]).float()
        info["human_time"] = torch.tensor(self._human_t.copy(), dtype=torch.float32)
        future = []
        for i in range(n):  # where the person will hold the object at the next control steps
            ts = self._human_t[i] + np.arange(1, NUM_FUTURE_POSES + 1) * CONTROL_DT * (not self._stopped[i])
            p, q = object_poses_at(self.scene_specs[i].trajectory, ts)
            future.append(np.stack([pose_from_pq(p[k], q[k]) for k in range(NUM_FUTURE_POSES)]))
        info["future_object_poses"] = torch.from_numpy(np.stack(future)).float()
        return info

    def _get_obs_extra(self, info: dict):
        return dict(
            tcp_pose=self._tcp.pose.raw_pose,
            goal_pos=torch.tensor(GOAL_CENTER, dtype=torch.float32).repeat(self.num_envs, 1),
            pointcloud=torch.from_numpy(np.stack([self.point_cloud(i) for i in range(self.num_envs)])),
        )

    def world_point_cloud(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """All object/hand points the wrist camera sees (world frame) and their labels."""
        cam_pose = _sapien_to_matrix(self._camera_link._objs[i].entity_pose)
        if self.camera_backend == "raycast":
            poses = {
                "object": self.object_world_pose(i),
                "hand": self.hand_world_pose(i),
                "left_finger": _sapien_to_matrix(self._fingers[0]._objs[i].entity_pose),
                "right_finger": _sapien_to_matrix(self._fingers[1]._objs[i].entity_pose),
            }
            return self._raycams[i].capture(cam_pose, poses)
        sensor = self._sensors["hand_camera"]
        self.scene.update_render()
        sensor.capture()
        obs = sensor.get_obs(rgb=False, depth=False, position=True, segmentation=True)
        params = sensor.get_params()
        ids = {
            int(self.object._objs[i].per_scene_id): cam.LABEL_OBJECT,
            int(self.hand._objs[i].per_scene_id): cam.LABEL_HAND,
        }
        return cam.sapien_camera_points(
            obs["position"][i].cpu().numpy(),
            obs["segmentation"][i].cpu().numpy(),
            params["cam2world_gl"][i].cpu().numpy(),
            ids,
        )

    def wrist_rgb(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 from the wrist camera (camera backend "sapien" only), for image policies."""
        if self.camera_backend != "sapien":
            raise ValueError("wrist_rgb needs camera='sapien' (the ray-cast camera has no colours)")
        sensor = self._sensors["hand_camera"]
        self.scene.update_render()
        sensor.capture()
        rgb = sensor.get_obs(rgb=True, depth=False, position=False, segmentation=False)["rgb"]
        return rgb[i].cpu().numpy().astype(np.uint8)

    def point_cloud(self, i: int) -> np.ndarray:
        """The policy's observation: (num_points, 5) in the end-effector frame with one-hot labels."""
        pts, labels = self.world_point_cloud(i)
        pts, labels = cam.sample_fixed(pts, labels, self.num_points, self._pc_rng[i])
        tcp_inv = np.linalg.inv(self.tcp_world_pose(i))
        return cam.encode_point_cloud(transform_points(tcp_inv, pts), labels)

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        """Reach the object, take it (release bonus), carry it to the goal; the hand is off limits."""
        tcp = self._tcp.pose.p
        obj = info["object_pose"][:, :3, 3].to(tcp.device)
        reach = 1 - torch.tanh(5 * torch.linalg.norm(tcp - obj, dim=1))
        released = info["released"].to(tcp.device).float()
        goal = torch.tensor(GOAL_CENTER, dtype=torch.float32, device=tcp.device)
        carry = (1 - torch.tanh(5 * torch.linalg.norm(tcp - goal, dim=1))) * released
        reward = reach + released + carry
        reward = torch.where(info["success"].to(tcp.device), torch.full_like(reward, 5.0), reward)
        reward = torch.where(info["fail"].to(tcp.device), torch.full_like(reward, -1.0), reward)
        return reward

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 5.0
