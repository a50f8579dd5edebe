"""Many envs of one task in classic (C) MuJoCo, stepped from the host: training data on a CPU.

On a CPU, MJX's physics cost about 1 ms per env step for this task, while C MuJoCo takes
about 0.1 ms, Python included (docs/BENCHMARKS.md). `BatchedClassicEnv` keeps one `MjData`
per env, steps them one after the other in C and computes the observations, rewards and
successes of all of them at once with the shared numpy code (`mjx_toolgym.obs`), so the
numbers are those of `ClassicToolEnv` (tests/test_classic_batch.py checks it step by step).
It resets each env where its episode ended, as `env.AutoResetEnv` does.

It covers the paper's task (the fixed grasp, with or without the anchor, any noise scale
and contact); the moving grasp, the randomisation and the contact feedback stay on the MJX
env (`unsupported_options` names them).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np

from mjx_toolgym import obs as obs_lib
from mjx_toolgym.assets import load_model, tooltip_offset
from mjx_toolgym.tasks import FEEDBACK_OPTIONS, TaskConfig, check_reach, moving_grasp, tool_spec


def unsupported_options(config: TaskConfig) -> list[str]:
    """The task options of `config` that `BatchedClassicEnv` does not simulate."""
    problems = []
    if moving_grasp(config):
        problems.append("the moving grasp")
    if config.randomize.enabled:
        problems.append("the physics randomisation")
    problems += [name for name in FEEDBACK_OPTIONS if getattr(config, name)]
    return problems


@dataclasses.dataclass(frozen=True)
class BatchStep:
    """What one step of all envs gives (leading axis: envs; float32 unless said).

    Attributes:
      obs: the observation each env is in now: a new episode's first where one ended.
      final_obs: the observation the step ended in (the episode's last where it ended).
      reward: the paper's reward of the step.
      terminated: 1 where the tool engaged (the episode ends, no bootstrap).
      truncated: 1 where the episode ran out of steps or its physics diverged.
      success: 1 where the true tooltip is engaged after the step.
      nonfinite: 1 where the physics diverged and the step was undone.
    """

    obs: np.ndarray
    final_obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray
    nonfinite: np.ndarray

    @property
    def done(self) -> np.ndarray:
        return np.maximum(self.terminated, self.truncated)


class BatchedClassicEnv:
    """`num_envs` envs of `tool` in C MuJoCo, reset and stepped together from numpy.

    Args:
      tool: the task, one of `mjx_toolgym.TOOLS`.
      config: its options (`tasks.make_task_config`); `unsupported_options` must be empty.
      num_envs: how many envs.
      seed: seeds the generator every episode is drawn from (screw pose, start pose, noise).

    Raises:
      ValueError: `config` asks for an option this env does not simulate, or `num_envs` < 1.
    """

    def __init__(self, tool: str, config: TaskConfig, num_envs: int, seed: int = 0):
        problems = unsupported_options(config)
        if problems:
            raise ValueError(
                f"{', '.join(problems)}: the classic-MuJoCo training envs simulate the fixed "
                "grasp without randomisation or feedback; drop them or train on impl 'jax'"
            )
        if num_envs < 1:
            raise ValueError(f"num_envs={num_envs}: must be a positive integer")
        self.tool_spec = tool_spec(tool)
        self.config = config
        self.num_envs = num_envs
        self.model = load_model(tool, config)
        self.tooltip_offset = tooltip_offset(self.model)
        check_reach(config, self.tooltip_offset)
        self._datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self._rng = np.random.default_rng(seed)
        self._qpos = np.zeros((num_envs, self.model.nq))
        self._qvel = np.zeros((num_envs, self.model.nv))
        self._screw_pos = np.zeros((num_envs, 3))
        self._screw_yaw = np.zeros(num_envs)
        self._noise = np.zeros((num_envs, 3))
        self._episode_step = np.zeros(num_envs, np.int64)

    @property
    def observation_size(self) -> int:
        return obs_lib.OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        return obs_lib.ACTION_SIZE

    def sample_episode(self) -> dict[str, np.ndarray]:
        """Draws one episode from the env's generator (`obs.episode_from_uniforms`)."""
        u = self._rng.random(obs_lib.NUM_EPISODE_UNIFORMS)
        return obs_lib.episode_from_uniforms(
            np, u, self.tool_spec, self.config, self.tooltip_offset
        )

    def reset_env(self, index: int, episode: dict[str, np.ndarray]) -> None:
        """Starts env `index` on `episode` (as `ClassicToolEnv.reset` starts one)."""
        data = self._datas[index]
        mujoco.mj_resetData(self.model, data)
        data.qpos[:] = episode["qpos"]
        data.ctrl[:] = episode["qpos"]
        data.mocap_pos[0] = episode["screw_pos"]
        data.mocap_quat[0] = obs_lib.screw_quat(np, np.asarray(episode["screw_yaw"]))
        mujoco.mj_forward(self.model, data)
        self._qpos[index] = data.qpos
        self._qvel[index] = data.qvel
        self._screw_pos[index] = episode["screw_pos"]
        self._screw_yaw[index] = episode["screw_yaw"]
        self._noise[index] = episode["noise"]
        self._episode_step[index] = 0

    def reset(self) -> np.ndarray:
        """Starts a fresh episode in every env; returns their observations."""
        for index in range(self.num_envs):
            self.reset_env(index, self.sample_episode())
        return self.observe()

    def observe(self) -> np.ndarray:
        """The envs' observations now, float32 (`obs.build_observation`)."""
        observation = obs_lib.build_observation(
            np,
            self._qpos,
            self.tooltip_offset,
            self._noise,
            self._screw_pos,
            self._screw_yaw,
            self.config.anchor,
        )
        return observation.astype(np.float32)

    def _physics(self, ctrl: np.ndarray) -> np.ndarray:
        """Steps every env `substeps` times on `ctrl`; False where one diverged (undone)."""
        finite = np.ones(self.num_envs, bool)
        for index, data in enumerate(self._datas):
            start_time = data.time
            data.ctrl[:] = ctrl[index]
            mujoco.mj_step(self.model, data, nstep=self.config.substeps)
            # On a bad state mj_step resets the Data itself (time back to 0, qpos to the
            # model's default), so the clock tells it apart from a finite step.
            ok = data.time > start_time and np.all(np.isfinite(data.qvel))
            if not ok:
                data.qpos[:] = self._qpos[index]
                data.qvel[:] = self._qvel[index]
                data.ctrl[:] = ctrl[index]
                data.time = start_time
                data.mocap_pos[0] = self._screw_pos[index]
                data.mocap_quat[0] = obs_lib.screw_quat(np, self._screw_yaw[index])
                mujoco.mj_forward(self.model, data)
                finite[index] = False
            self._qpos[index] = data.qpos
            self._qvel[index] = data.qvel
        return finite

    def step(self, action: np.ndarray) -> BatchStep:
        """One control step of every env on `action` (num_envs, 4), then the resets."""
        action = np.asarray(action, np.float64)
        if action.shape != (self.num_envs, obs_lib.ACTION_SIZE):
            raise ValueError(
                f"action shape {action.shape}: expected ({self.num_envs}, {obs_lib.ACTION_SIZE})"
            )
        ctrl = obs_lib.next_ctrl(np, self._qpos, action, self.config)
        finite = self._physics(ctrl) & np.all(np.isfinite(ctrl), axis=-1)
        final_obs = self.observe()
        pos_err, yaw_err = obs_lib.task_errors(
            np, self._qpos, self.tooltip_offset, self._screw_pos, self._screw_yaw, self.tool_spec
        )
        success = obs_lib.is_success(np, pos_err, yaw_err, self.tool_spec)
        self._episode_step += 1
        terminated = success & self.config.success_terminates & finite
        truncated = ((self._episode_step >= self.config.episode_length) | ~finite) & ~terminated
        for index in np.flatnonzero(terminated | truncated):
            self.reset_env(int(index), self.sample_episode())
        as_float = lambda flags: flags.astype(np.float32)  # noqa: E731
        return BatchStep(
            obs=self.observe(),
            final_obs=final_obs,
            reward=obs_lib.reward(np, pos_err, yaw_err).astype(np.float32),
            terminated=as_float(terminated),
            truncated=as_float(truncated),
            success=as_float(success),
            nonfinite=as_float(~finite),
        )

    def state_dict(self) -> dict[str, Any]:
        """The envs' joint positions and episodes (for tests and diagnostics)."""
        return {
            "qpos": self._qpos.copy(),
            "screw_pos": self._screw_pos.copy(),
            "screw_yaw": self._screw_yaw.copy(),
            "noise": self._noise.copy(),
            "episode_step": self._episode_step.copy(),
        }
