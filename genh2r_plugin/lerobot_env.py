"""The handover benchmark as a LeRobot env: ``lerobot-eval --env.type=genh2r``.

``GenH2REnv`` (the ``EnvConfig``) builds vector envs of ``GenH2RGymEnv``, a single-scene gym env over
``GenH2R-Handover-v0`` that speaks LeRobot's observation keys (``pointcloud`` -> ``observation.pointcloud``,
``agent_pos`` -> ``observation.state``, ``environment_state``, optional ``pixels/wrist``), so any LeRobot
policy can be evaluated on the same scenes.

Which scene an episode plays: ``lerobot-eval`` seeds episode k with ``--seed + k``; the env maps that
seed to scene ``scene_start + k`` (mod ``num_scenes``), so the first ``n_episodes`` scenes of the range
are evaluated in order whatever ``--seed`` and ``--eval.batch_size`` are.

Every run also writes HandoverSim's metrics (S, T, AS, the failure breakdown; ``genh2r_metrics.json``)
and the success-vs-time curve (``genh2r_success_curve.png``) beside LeRobot's ``eval_info.json``.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import NEW_ROLLOUT_OPTION, freeze_after_episode_end
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from . import lerobot_compat
from .constants import CONTROL_DT, ENV_ID, METRICS_FILE, OBS_POINTCLOUD, TASK
from .geometry import ACTION_DIM, MAX_DELTA_POS, MAX_DELTA_ROT
from .observation import ENV_STATE_DIM, STATE_DIM, policy_observation

log = logging.getLogger("genh2r.lerobot_env")

CURVE_FILE = "genh2r_success_curve.png"
ACTION_LOW = np.array([-MAX_DELTA_POS] * 3 + [-MAX_DELTA_ROT] * 3 + [-1.0], np.float32)


@EnvConfig.register_subclass("genh2r")
@dataclass
class GenH2REnv(EnvConfig):
    """GenH2R-Sim handovers. ``num_scenes=None`` evaluates from ``scene_start`` to the end of the split."""

    task: str | None = ENV_ID
    fps: int = 8  # LeRobot wants an int; the control step is 0.13 s (7.69 Hz), used for videos
    split: str = "simple_test"
    scene_start: int = 0
    num_scenes: int | None = None
    camera: str = "raycast"  # "raycast" (CPU, fast) or "sapien" (rendered depth, needs Vulkan)
    num_points: int = 1024
    object_source: str | None = None  # a folder of user meshes instead of the procedural objects
    wrist_pixels: bool = False  # also give the wrist camera's RGB as ``pixels/wrist`` (SAPIEN camera)
    wrist_size: int = 128
    episode_length: int = 100  # T_max = 13 s at 0.13 s per step
    video_size: int = 512  # side of the frames render() gives LeRobot's eval videos
    seed_base: int = 1000  # the seed of episode 0 (lerobot-eval's default --seed); found from the run
    metrics_dir: str | None = None  # default: the run's output_dir (beside eval_info.json)
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        self.validate()
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "pointcloud": PolicyFeature(type=FeatureType.STATE, shape=(self.num_points, 4)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
        }
        self.features_map = {
            ACTION: ACTION,
            "pointcloud": OBS_POINTCLOUD,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
        }
        if self.wrist_pixels:
            self.features["pixels/wrist"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.wrist_size, self.wrist_size, 3)
            )
            self.features_map["pixels/wrist"] = f"{OBS_IMAGES}.wrist"

    def validate(self) -> None:
        """Every option is checked before an env is built (names the option and the allowed values)."""
        from .scenes import check_split
        from .sim.camera import CAMERA_BACKENDS

        info = check_split(self.split)
        if not 0 <= self.scene_start < info.size:
            raise ValueError(
                f"env.scene_start={self.scene_start} out of range for split {self.split!r}: "
                f"allowed 0..{info.size - 1}"
            )
        if self.num_scenes is not None and not 1 <= self.num_scenes <= info.size - self.scene_start:
            raise ValueError(
                f"env.num_scenes={self.num_scenes} out of range: allowed 1.."
                f"{info.size - self.scene_start} for split {self.split!r} from {self.scene_start}"
            )
        if self.camera not in CAMERA_BACKENDS:
            raise ValueError(f"env.camera={self.camera!r}; allowed: {list(CAMERA_BACKENDS)}")
        if self.num_points < 1:
            raise ValueError(f"env.num_points must be >= 1, got {self.num_points}")
        if self.episode_length < 1:
            raise ValueError(f"env.episode_length must be >= 1, got {self.episode_length}")
        if not 16 <= self.video_size <= 2048:
            raise ValueError(f"env.video_size={self.video_size} out of range: allowed 16..2048")
        if self.wrist_pixels or self.camera == "sapien":
            from .sim.render_check import has_render_device

            if not has_render_device():
                raise ValueError(
                    "env.camera='sapien' and env.wrist_pixels need a Vulkan render device and "
                    "this machine has none; use env.camera='raycast' or run scripts/setup.sh"
                )

    @property
    def scene_indices(self) -> list[int]:
        from .scenes import check_split

        end = check_split(self.split).size if self.num_scenes is None else self.scene_start + self.num_scenes
        return list(range(self.scene_start, end))

    @property
    def gym_kwargs(self) -> dict:
        return dict(
            split=self.split,
            scene_indices=self.scene_indices,
            seed_base=self.seed_base,
            camera=self.camera,
            num_points=self.num_points,
            object_source=self.object_source,
            wrist_pixels=self.wrist_pixels,
            wrist_size=self.wrist_size,
            episode_length=self.episode_length,
            video_size=self.video_size,
        )

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        run = lerobot_compat.running_pipeline_config(self)
        if run is not None and getattr(run, "seed", None) is not None:
            self.seed_base = int(run.seed)
        kwargs = self.gym_kwargs
        env_fns = [freeze_after_episode_end(partial(GenH2RGymEnv, **kwargs)) for _ in range(n_envs)]
        mode = dict(autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(env_fns, context="forkserver", **mode)
        else:
            vec = gym.vector.SyncVectorEnv(env_fns, **mode)
        out = (
            Path(self.metrics_dir) if self.metrics_dir else Path(getattr(run, "output_dir", "outputs/genh2r"))
        )
        n_episodes = getattr(getattr(run, "eval", None), "n_episodes", None)
        return {self.type: {0: HandoverMetricsRecorder(vec, out, n_episodes=n_episodes, config=asdict(self))}}


class GenH2RGymEnv(gym.Env):
    """One ``GenH2R-Handover-v0`` scene at a time, with numpy observations in LeRobot's keys."""

    # a Fraction, not a float: PyAV (LeRobot's video writer) needs a rational frame rate
    metadata = {"render_modes": ["rgb_array"], "render_fps": Fraction(1) / Fraction(str(CONTROL_DT))}

    def __init__(
        self,
        split: str,
        scene_indices: list[int],
        seed_base: int = 1000,
        camera: str = "raycast",
        num_points: int = 1024,
        object_source: str | None = None,
        wrist_pixels: bool = False,
        wrist_size: int = 128,
        episode_length: int = 100,
        video_size: int = 512,
    ):
        import genh2r_plugin.sim  # noqa: F401  (registers the ManiSkill task in a fresh worker)

        n = len(scene_indices)
        # The task plays scene_indices[seed % n]; rotate so that seed_base + k plays scene_indices[k].
        rotated = [scene_indices[(j - seed_base) % n] for j in range(n)]
        self._env = gym.make(
            ENV_ID,
            num_envs=1,
            render_mode="rgb_array",
            max_episode_steps=episode_length,
            split=split,
            scene_indices=rotated,
            camera="sapien" if wrist_pixels else camera,
            camera_size=wrist_size,
            num_points=num_points,
            object_source=object_source,
            human_render_camera_configs=dict(width=video_size, height=video_size),
        )
        self.wrist_pixels = wrist_pixels
        self._max_episode_steps = episode_length
        self.render_mode = "rgb_array"
        spaces = {
            "pointcloud": gym.spaces.Box(-32768, 32767, (num_points, 4), np.int16),
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32),
            "environment_state": gym.spaces.Box(-np.inf, np.inf, (ENV_STATE_DIM,), np.float32),
        }
        if wrist_pixels:
            spaces["pixels"] = gym.spaces.Dict(
                {"wrist": gym.spaces.Box(0, 255, (wrist_size, wrist_size, 3), np.uint8)}
            )
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(ACTION_LOW, -ACTION_LOW, (ACTION_DIM,), np.float32)
        self.task_description = TASK
        self.task = TASK

    def _observation(self, obs: dict) -> dict:
        out = policy_observation(self._env, obs)
        if self.wrist_pixels:
            out["pixels"] = {"wrist": self._env.unwrapped.wrist_rgb(0)}
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = {k: v for k, v in (options or {}).items() if k != NEW_ROLLOUT_OPTION}
        obs, info = self._env.reset(seed=seed, options=options)
        return self._observation(obs), self._info(info)

    def step(self, action):
        action = np.asarray(action, np.float32).reshape(1, ACTION_DIM)
        obs, reward, terminated, truncated, info = self._env.step(action)
        return (
            self._observation(obs),
            float(reward[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            self._info(info),
        )

    def _info(self, info: dict) -> dict:
        from .sim.rules import Outcome

        code = int(info["outcome"][0])
        return {
            "is_success": bool(info["success"][0]),
            "outcome": Outcome(code).label if code else "running",
            "outcome_time": float(info["outcome_time"][0]),
            "elapsed_time": float(info["elapsed_time"][0]),
            "scene_index": int(self._env.unwrapped.scene_specs[0].index),
            "close_time": float(info["close_time"][0]),
            "release_time": float(info["release_time"][0]),
        }

    def render(self) -> np.ndarray:
        return self._env.render()[0].cpu().numpy().astype(np.uint8)

    def close(self):
        self._env.close()


def _json_number(value):
    """A value for the metrics' JSON, which has no nan: nan (a time that never came, a mean of nothing)
    becomes null."""
    return None if isinstance(value, float) and np.isnan(value) else value


class HandoverMetricsRecorder(gym.vector.VectorWrapper):
    """Records each sub-env's first episode end per rollout (what ``lerobot-eval`` counts) and writes
    HandoverSim's metrics and the success-vs-time curve when the env is closed."""

    def __init__(self, env: gym.vector.VectorEnv, out_dir: Path, n_episodes: int | None, config: dict):
        super().__init__(env)
        self.out_dir, self.n_episodes, self.config = Path(out_dir), n_episodes, config
        self.records: list[dict] = []
        self._rollout = -1
        self._live = np.zeros(self.num_envs, bool)
        self._policy_time = np.zeros(self.num_envs)
        self._steps = np.zeros(self.num_envs, int)
        self._last_step_end: float | None = None
        self._render_time = 0.0  # rendering for LeRobot's videos, not the policy's time
        self._written = False

    def reset(self, *, seed=None, options=None):
        self._rollout += 1
        self._live[:] = True
        self._policy_time[:] = 0.0
        self._steps[:] = 0
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_step_end = time.perf_counter()
        return obs, info

    def step(self, actions):
        started = time.perf_counter()
        if self._last_step_end is not None:  # the time between two steps, less rendering: the policy's
            self._policy_time[self._live] += started - self._last_step_end - self._render_time
            self._steps[self._live] += 1
        self._render_time = 0.0
        obs, reward, terminated, truncated, info = self.env.step(actions)
        ended = (np.asarray(terminated) | np.asarray(truncated)) & self._live
        source = info.get("final_info", info)  # SAME_STEP autoreset: the ended episode's info is there
        for i in np.flatnonzero(ended):
            self.records.append(self._record(source, i))
            self._live[i] = False
        self._last_step_end = time.perf_counter()
        return obs, reward, terminated, truncated, info

    def _record(self, info: dict, i: int) -> dict:
        outcome = str(info["outcome"][i])
        if outcome == "running":  # truncated at T_max without a decision
            outcome = "timeout"
        return {
            "rollout": self._rollout,
            "env": int(i),
            "scene_index": int(info["scene_index"][i]),
            "outcome": outcome,
            "time": float(info["outcome_time"][i])
            if outcome != "timeout"
            else float(info["elapsed_time"][i]),
            "planning_time": float(self._policy_time[i] / max(self._steps[i], 1)),
            **{k: _json_number(float(info[k][i])) for k in ("close_time", "release_time")},
        }

    def call(self, name: str, *args, **kwargs):
        started = time.perf_counter()
        out = self.env.call(name, *args, **kwargs)
        if name == "render":
            self._render_time += time.perf_counter() - started
        return out

    def get_attr(self, name: str):
        return self.env.get_attr(name)

    def episode_results(self) -> list[dict]:
        """In LeRobot's episode order (rollout, then env), cut at ``n_episodes``."""
        ordered = sorted(self.records, key=lambda r: (r["rollout"], r["env"]))
        return ordered[: self.n_episodes] if self.n_episodes else ordered

    def write_metrics(self) -> Path | None:
        from .sim.metrics import EpisodeResult, compute_metrics, failure_phases
        from .viz import plot_success_curves

        records = self.episode_results()
        if not records:
            return None
        results = [EpisodeResult.from_record(r) for r in records]
        metrics = compute_metrics(results)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = self.out_dir / METRICS_FILE
        values = {k: _json_number(v) for k, v in metrics.to_dict().items()}
        payload = {
            "summary": metrics.summary(),
            **values,
            "failure_phases": failure_phases(results),
            "episodes": records,
            "env": self.config,
        }
        path.write_text(json.dumps(payload, indent=2, default=str, allow_nan=False))
        plot_success_curves({self.config.get("split", "genh2r"): results}, self.out_dir / CURVE_FILE)
        log.info("GenH2R metrics (%s): %s -> %s", self.config.get("split"), metrics.summary(), path)
        return path

    def close(self, **kwargs):
        try:
            if not self._written:  # LeRobot may close twice
                self._written = self.write_metrics() is not None
        finally:
            self.env.close(**kwargs)
