"""The ToolGym tasks in MJX: pure-functional envs with brax's `Env` API.

`ToolEnv` holds only static things (the models, the tool's offset, the config); all that
changes lives in `brax.envs.base.State`. One env is one episode stream: `step` counts the
episode's steps and reports termination (engaged on the screw) apart from truncation (time
limit, or a non-finite physics state); `AutoResetEnv` starts a new episode, with freshly drawn
noise, wherever one ended, keeping the true final observation in `info["final_obs"]`.
"""

from __future__ import annotations

from typing import Any

# isort: split
# Before brax and mujoco.mjx: it makes mujoco.mjx's first import, Warp's probe off stdout.
from mjx_toolgym._compat import quiet_mjx  # noqa: F401

# isort: split
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from mujoco import mjx

from mjx_toolgym import feedback, randomize
from mjx_toolgym import obs as obs_lib
from mjx_toolgym._compat import MJX_IMPLS, check_warp_importable
from mjx_toolgym.assets import load_model, tooltip_offset
from mjx_toolgym.engagement import engagement, engagement_geometry
from mjx_toolgym.tasks import TaskConfig, check_reach, make_task_config, moving_grasp, tool_spec

# MJX's physics, jitted once for the process: jit keeps one trace per argument shapes, so the
# programs that reset or step a task (the auto-reset inside a step, the training epoch, the
# held-out evaluation, every env of the same model) trace MuJoCo's forward pass once between
# them, where inlined calls traced it again at each call site. Tracing is most of the time a
# program takes to build on a CPU, even when the compiled program comes from the cache.
_jax_forward = jax.jit(mjx.forward)
_jax_step = jax.jit(mjx.step)

METRIC_NAMES = (
    "success",
    "pos_error",
    "yaw_error",
    "nonfinite",
    "engaged",
    "penetration",
    "deepest_penetration",
)


class ToolEnv(Env):
    """One ToolGym task in MJX.

    Attributes:
      tool: the tool's name.
      tool_spec: the tool's `ToolSpec`.
      config: the `TaskConfig`.
      mj_model: the C MuJoCo model (for rendering and the classic twin).
      mjx_model: the same model on the device, built for `impl`.
      impl: the MJX implementation, "jax" (default) or "warp" (MuJoCo Warp's GPU kernels).
      warp_num_envs: with impl "warp", how many envs one vmapped call steps (None for "jax").
      obs_layout: slice of the observation for `ee_pose`, `tooltip_pose`, `screw_pose`
        and the contact feedback's parts (`feedback.observation_layout`).
      engagement: the tool's `engagement.EngagementGeometry`, read from `mj_model`.
    """

    def __init__(
        self,
        tool: str,
        config: TaskConfig,
        model_path: str | None = None,
        impl: str = "jax",
        warp_num_envs: int | None = None,
    ):
        _check_impl(impl, warp_num_envs)
        if impl == "warp" and config.randomize.enabled:
            raise ValueError(
                "randomize: the physics randomisation runs on impl 'jax' only (the head's "
                "meshes are the JAX implementation's); use impl='jax' or randomize='none'"
            )
        self.tool = tool
        self.tool_spec = tool_spec(tool)
        self.config = config
        self.impl = impl
        self.warp_num_envs = warp_num_envs
        self.mj_model = load_model(tool, config, model_path)
        self.mjx_model = mjx.put_model(self.mj_model, impl=impl)
        self._data_sizes = {}
        if impl == "warp":
            # MuJoCo Warp keeps one contact list for all the worlds of a call, so it is sized
            # for the whole batch; constraint rows are per world. Both get what the JAX
            # implementation allocates per env, so neither backend drops a contact.
            per_env = mjx.make_data(self.mj_model, impl="jax")._impl
            self._data_sizes = {
                "naconmax": warp_num_envs * per_env.contact.dist.shape[0],
                "njmax": per_env.efc_J.shape[0],
            }
        self.tooltip_offset = tooltip_offset(self.mj_model)
        check_reach(config, self.tooltip_offset)
        self.obs_layout = feedback.observation_layout(config)
        self._wrench = feedback.wrench_slice(self.mj_model) if config.wrist_ft else None
        self._wrist_site = self.mj_model.site(feedback.WRIST_SITE).id if config.wrist_ft else None
        self._tool_body = self.mj_model.body("tool").id
        self._moving_grasp = moving_grasp(config)
        self._randomize = config.randomize if config.randomize.enabled else None
        self._targets = randomize.targets(self.mj_model) if self._randomize else None
        self.engagement = engagement_geometry(self.mj_model, self.tool_spec)

    @property
    def observation_size(self) -> int:
        return feedback.observation_size(self.config)

    @property
    def action_size(self) -> int:
        return obs_lib.ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    def sample_episode(self, key: jax.Array) -> dict[str, jax.Array]:
        """Draws one episode's screw pose, start pose, noise and grasp from `key`."""
        u = jax.random.uniform(key, (obs_lib.NUM_EPISODE_UNIFORMS,))
        episode = obs_lib.episode_from_uniforms(
            jnp, u, self.tool_spec, self.config, jnp.asarray(self.tooltip_offset, jnp.float32)
        )
        if self._moving_grasp:
            # A key of its own, so the fixed-grasp episodes of a key stay what they were. Its
            # fold-in index is past the draw above: threefry makes element i of that draw
            # from the block fold_in(key, i) is, so an index below 11 would reuse a block.
            grasp_key = jax.random.fold_in(key, obs_lib.NUM_EPISODE_UNIFORMS)
            grasp_u = jax.random.uniform(grasp_key, (obs_lib.NUM_GRASP_UNIFORMS,))
            episode["grasp"] = obs_lib.grasp_from_uniforms(jnp, grasp_u, self.config)
        else:
            episode["grasp"] = jnp.zeros((3,))
        if self._randomize is not None:
            # A key of its own too: past the episode draw's blocks 0-10 and the grasp's 11.
            index = obs_lib.NUM_EPISODE_UNIFORMS + obs_lib.NUM_GRASP_UNIFORMS
            episode.update(randomize.sample(jax.random.fold_in(key, index), self._randomize))
        return episode

    def reset(self, rng: jax.Array) -> State:
        """Starts an episode; `rng` fixes its screw pose, start pose and noise."""
        episode_key, next_key = jax.random.split(rng)
        return self.reset_to(self.sample_episode(episode_key), next_key)

    def reset_to(
        self, episode: dict[str, jax.Array], key: jax.Array, forward: bool = True
    ) -> State:
        """Starts the episode `episode` (as from `sample_episode`).

        Args:
          episode: `screw_pos`, `screw_yaw`, `qpos`, `noise` and optionally `grasp` and the
            randomisation's draw (`randomize.DRAW_FIELDS`), as `sample_episode` returns.
            `grasp` moves the tool in the hand only where the config has a moving grasp,
            and the draw applies only where the config randomises (a missing entry is
            neutral); elsewhere they are ignored, as the classic env does.
          key: seeds the episodes that follow (auto-reset).
          forward: run MuJoCo's forward pass so that `pipeline_state` holds positions; the
            observation does not need it.
        """
        # Warp's data is allocated from the C model (MJX's rule); JAX's from the device model.
        source = self.mj_model if self.impl == "warp" else self.mjx_model
        data = mjx.make_data(source, impl=self.impl, **self._data_sizes)
        qpos = jnp.asarray(episode["qpos"], jnp.float32)
        data = data.replace(
            qpos=qpos,
            ctrl=qpos,
            mocap_pos=jnp.asarray(episode["screw_pos"], jnp.float32)[None],
            mocap_quat=obs_lib.screw_quat(jnp, jnp.asarray(episode["screw_yaw"], jnp.float32))[
                None
            ],
        )
        grasp = jnp.asarray(episode.get("grasp", jnp.zeros((3,))), jnp.float32)
        rand = None
        if self._randomize is not None:
            draw = randomize.draw_of(episode)
            rand = randomize.mjx_state(draw, key, self._randomize, obs_lib.ACTION_SIZE)
        if forward:
            forward = _jax_forward if self.impl == "jax" else mjx.forward
            data = forward(self._model_for(grasp, rand), data)
        info = {
            "key": key,
            "noise": jnp.asarray(episode["noise"], jnp.float32),
            "grasp": grasp,
            "screw_pos": jnp.asarray(episode["screw_pos"], jnp.float32),
            "screw_yaw": jnp.asarray(episode["screw_yaw"], jnp.float32),
            "episode_step": jnp.zeros((), jnp.int32),
            "truncated": jnp.zeros(()),
            "terminated": jnp.zeros(()),
        }
        if rand is not None:
            info["randomize"] = rand
        if feedback.has_state(self.config):
            noise = None if rand is None else rand.get("pose_noise")
            pose = feedback.observed_ee_pose(jnp, qpos, noise)
            info["feedback"] = feedback.init_state(jnp, self.config, pose)
        observation, reward, metrics = self._measure(data, info)
        return State(data, observation, reward, jnp.zeros(()), metrics, info)

    def _measure(self, data: mjx.Data, info: dict[str, Any]):
        offset = jnp.asarray(self.tooltip_offset, jnp.float32)
        observation = obs_lib.build_observation(
            jnp,
            data.qpos,
            offset,
            info["noise"],
            info["screw_pos"],
            info["screw_yaw"],
            self.config.anchor,
            self._grasp(info),
            info.get("randomize", {}).get("pose_noise"),
            self._feedback_observation(data, info),
        )
        pos_err, yaw_err = obs_lib.task_errors(
            jnp,
            data.qpos,
            offset,
            info["screw_pos"],
            info["screw_yaw"],
            self.tool_spec,
            self._grasp(info),
        )
        engaged, depth = engagement(
            jnp,
            data.qpos,
            offset,
            info["screw_pos"],
            info["screw_yaw"],
            self.engagement,
            self._contact_dist(data),
            self._grasp(info),
        )
        metrics = {
            "success": obs_lib.is_success(jnp, pos_err, yaw_err, self.tool_spec).astype(
                jnp.float32
            ),
            "pos_error": pos_err,
            "yaw_error": yaw_err,
            "nonfinite": jnp.zeros(()),
            "engaged": engaged.astype(jnp.float32),
            "penetration": depth,
            "deepest_penetration": depth,
        }
        return observation, obs_lib.reward(jnp, pos_err, yaw_err), metrics

    def _feedback_observation(self, data: mjx.Data, info: dict[str, Any]) -> jax.Array | None:
        wrench = None if self._wrench is None else data.sensordata[self._wrench]
        return feedback.observation(jnp, self.config, info.get("feedback", {}), wrench)

    def _contact_dist(self, data: mjx.Data) -> jax.Array | None:
        """The distances of the contacts of the step's last physics step; None under Warp.

        MuJoCo Warp's contact list is shared by the worlds of a call, not per env.
        """
        return data._impl.contact.dist if self.impl == "jax" else None

    def _grasp(self, info: dict[str, Any]) -> jax.Array | None:
        return info["grasp"] if self._moving_grasp else None

    def _model_for(self, grasp: jax.Array, rand: dict[str, Any] | None = None) -> mjx.Model:
        """The model with the tool where this episode's grasp holds it (fixed grasp: as is),
        and the randomisation's draw in `rand` applied (None: as is).

        Under `vmap` the replaced fields become per-env, the way MJX batches models for
        domain randomisation; every other field stays shared.
        """
        model = self.mjx_model
        if rand is not None:
            model = randomize.apply_mjx(model, rand, self._targets, self._randomize)
        if not self._moving_grasp:
            return model
        nominal = model.body_pos[self._tool_body]
        pos, quat = obs_lib.grasped_tool_pose(jnp, nominal, grasp)
        fields = {
            "body_pos": model.body_pos.at[self._tool_body].set(pos),
            "body_quat": model.body_quat.at[self._tool_body].set(quat),
        }
        if self._wrist_site is not None:
            site_pos, site_quat = feedback.wrist_site_pose(jnp, nominal, grasp)
            fields["site_pos"] = model.site_pos.at[self._wrist_site].set(site_pos)
            fields["site_quat"] = model.site_quat.at[self._wrist_site].set(site_quat)
        return model.replace(**fields)

    def _physics(
        self, data: mjx.Data, ctrl: jax.Array, grasp: jax.Array, rand: dict | None = None
    ) -> mjx.Data:
        data = data.replace(ctrl=ctrl)
        model = self._model_for(grasp, rand)
        step = _jax_step if self.impl == "jax" else mjx.step
        return jax.lax.fori_loop(0, self.config.substeps, lambda _, d: step(model, d), data)

    def step(self, state: State, action: jax.Array) -> State:
        """Advances one control step (`config.substeps` physics steps)."""
        before = state.pipeline_state
        info = state.info
        if "feedback" in info:
            noise = info.get("randomize", {}).get("pose_noise")
            pose = feedback.observed_ee_pose(jnp, before.qpos, noise)
            advanced = feedback.advance(jnp, info["feedback"], self.config, action, pose)
            info = {**info, "feedback": advanced}
        if self._randomize is not None:
            action, rand = randomize.mjx_advance(info["randomize"], action, self._randomize)
            info = {**info, "randomize": rand}
        ctrl = obs_lib.next_ctrl(jnp, before.qpos, action, self.config)
        after = self._physics(before, ctrl, info["grasp"], info.get("randomize"))
        finite = (
            jnp.all(jnp.isfinite(after.qpos))
            & jnp.all(jnp.isfinite(after.qvel))
            & jnp.all(jnp.isfinite(ctrl))
        )
        # A diverged state is replaced by the last finite one, so nothing non-finite reaches
        # an observation or a reward; the episode is then cut (truncation, not termination:
        # its value is not zero).
        # (`Data.where`, not a tree_map: Warp's contact list is shared by the batch.)
        data = before.where(finite, after)
        observation, reward, metrics = self._measure(data, info)
        metrics["nonfinite"] = 1.0 - finite.astype(jnp.float32)
        # A new episode (episode_step 0, as reset and the auto-reset leave it) starts afresh.
        deepest = jnp.where(info["episode_step"] > 0, state.metrics["deepest_penetration"], 0.0)
        metrics["deepest_penetration"] = jnp.maximum(deepest, metrics["penetration"])
        episode_step = info["episode_step"] + 1
        terminated = (metrics["success"] > 0) & self.config.success_terminates & finite
        truncated = ((episode_step >= self.config.episode_length) | ~finite) & ~terminated
        info = {
            **info,
            "episode_step": episode_step,
            "truncated": truncated.astype(jnp.float32),
            "terminated": terminated.astype(jnp.float32),
        }
        done = (terminated | truncated).astype(jnp.float32)
        return state.replace(
            pipeline_state=data,
            obs=observation,
            reward=reward,
            done=done,
            # Keep entries outer wrappers added (brax's EvalWrapper adds `reward`): a scan
            # over steps needs the state's structure unchanged.
            metrics={**state.metrics, **metrics},
            info=info,
        )


class AutoResetEnv(Wrapper):
    """Starts a new episode wherever one ended, drawing new noise from the env's own key.

    Unlike brax's `AutoResetWrapper`, which restores a cached first state, every reset here is
    a real `reset`: screw pose, start pose and tooltip noise are resampled. The transition's
    reward, done flags and metrics are kept; `info["final_obs"]` holds the observation the
    episode ended in (for bootstrapping through truncation) while `obs` is already the new
    episode's first.
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(info={**state.info, "final_obs": state.obs})

    def step(self, state: State, action: jax.Array) -> State:
        stepped = self.env.step(state, action)
        episode_key, next_key = jax.random.split(stepped.info["key"])
        # No forward pass: the observation is computed from qpos, and the next mjx.step
        # recomputes everything else, so a reset costs no physics.
        fresh = self.env.reset_to(self.env.sample_episode(episode_key), next_key, forward=False)
        done = stepped.done > 0

        def pick(new, old):
            return jnp.where(done, new, old)

        info = {
            **stepped.info,
            "key": jnp.where(done, next_key, stepped.info["key"]),
            "noise": pick(fresh.info["noise"], stepped.info["noise"]),
            "grasp": pick(fresh.info["grasp"], stepped.info["grasp"]),
            "screw_pos": pick(fresh.info["screw_pos"], stepped.info["screw_pos"]),
            "screw_yaw": pick(fresh.info["screw_yaw"], stepped.info["screw_yaw"]),
            "episode_step": pick(fresh.info["episode_step"], stepped.info["episode_step"]),
            "final_obs": stepped.obs,
        }
        for name in ("randomize", "feedback"):
            if name in info:
                info[name] = jax.tree_util.tree_map(pick, fresh.info[name], stepped.info[name])
        data = stepped.pipeline_state.where(done, fresh.pipeline_state)
        return stepped.replace(pipeline_state=data, obs=pick(fresh.obs, stepped.obs), info=info)


def _check_impl(impl: str, warp_num_envs: int | None) -> None:
    if impl not in MJX_IMPLS:
        raise ValueError(f"impl={impl!r}: choose one of {', '.join(MJX_IMPLS)}")
    if impl == "warp":
        if not isinstance(warp_num_envs, int) or isinstance(warp_num_envs, bool):
            raise ValueError(
                f"warp_num_envs={warp_num_envs!r}: impl 'warp' needs the number of envs one "
                "vmapped call steps (a positive integer), to size its shared contact list"
            )
        if warp_num_envs <= 0:
            raise ValueError(f"warp_num_envs={warp_num_envs!r}: must be a positive integer")
        problem = check_warp_importable()
        if problem:  # else MJX fails deep inside put_model, naming none of this
            raise ValueError(f"impl='warp': {problem}")
    elif warp_num_envs is not None:
        raise ValueError(
            f"warp_num_envs={warp_num_envs!r}: only impl 'warp' takes it; leave it out "
            f"for impl {impl!r}"
        )


def make_env(
    tool: str,
    *,
    auto_reset: bool = True,
    model_path: str | None = None,
    impl: str = "jax",
    warp_num_envs: int | None = None,
    **overrides: Any,
) -> ToolEnv | AutoResetEnv:
    """Builds the MJX env of one ToolGym task.

    Args:
      tool: one of `mjx_toolgym.TOOLS`.
      auto_reset: wrap in `AutoResetEnv` (the default, what training uses); False gives the
        bare `ToolEnv`, which sets `done` when an episode ends and never resets: stepping it
        on continues the same physics, and `done` is recomputed at every step (a caller
        takes an episode's outcome at its first `done`, as `evaluate.run_mjx` does).
      model_path: an MJCF file to use instead of the packaged one.
      impl: the MJX implementation (`MJX_IMPLS`): "jax", or "warp" (needs warp-lang; what it
        supports is MuJoCo Warp's, and the bench measures it beside "jax").
      warp_num_envs: impl "warp" only, and then required: the envs that one vmapped call
        steps. MuJoCo Warp's contact list is shared by all of them and sized for this many.
      **overrides: fields of `TaskConfig` (e.g. `anchor=False`, `episode_length=100`).

    Returns:
      An env with brax's API: `reset(key)`, `step(state, action)`, `observation_size`,
      `action_size`; plus `obs_layout`, `mj_model`, `mjx_model`, `tool_spec`, `config`.

    Raises:
      ValueError: an unknown tool or option, or an out-of-range value.
    """
    spec = tool_spec(tool)
    env = ToolEnv(spec.name, make_task_config(**overrides), model_path, impl, warp_num_envs)
    return AutoResetEnv(env) if auto_reset else env


def random_rollout(env: Env, key: jax.Array, num_envs: int, num_steps: int):
    """Runs `num_steps` of uniform random actions in `num_envs` envs; returns the states."""
    reset_key, action_key = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))

    def body(state, key):
        action = jax.random.uniform(key, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
        state = jax.vmap(env.step)(state, action)
        return state, state

    return jax.lax.scan(body, state, jax.random.split(action_key, num_steps))
