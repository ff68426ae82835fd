"""td3-dwa from Python.

- :class:`NavEnv`: a Gymnasium environment for any preset or scenario file,
  with the observation encoding, action mapping, reward and episodes of
  ``launch train`` (``reset(seed=e)`` is training episode ``e``; with
  ``mode="eval"``, evaluation seed ``e``, as ``launch bench --seed-start e``).
- :class:`NavVecEnv`: ``n`` of them stepped in one Rust call (Gymnasium's
  vector API, same-step autoreset).
- Registered with Gymnasium on import: ``gymnasium.make("td3dwa/Room10x15-v0")``,
  one id per preset (:data:`ENV_IDS`), and ``td3dwa/Nav-v0`` for a scenario
  file (``scenario=PATH``); ``gymnasium.make_vec`` builds :class:`NavVecEnv`.
- :class:`Planner`: DWA, TEB, TD3-DWA, DQN-DWA (and TD3, DQN, gap): reset on
  an environment, then ``act(observation) -> (v, w)``.
- :func:`bench`: ``launch bench``'s figures as a list of dicts.
- :class:`Policy`: a trained policy's raw outputs, and its safetensors.

Everything runs in the project's Rust code; this module only adapts it.
"""

from __future__ import annotations

import json
from typing import Any, Iterable

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from . import _native
from ._native import Observation, Planner, Policy

__all__ = [
    "ENV_IDS",
    "PRESETS",
    "NavEnv",
    "NavVecEnv",
    "Observation",
    "Planner",
    "Policy",
    "bench",
    "rust_steps_per_s",
]

rust_steps_per_s = _native.rust_steps_per_s
#: Every preset scenario's name (the paper's rooms, their ``-blind`` and
#: ``-actors`` forms).
PRESETS: list[str] = list(_native.PRESETS)


def _observation_space(sectors: int, pedestrians: int) -> gym.spaces.Box:
    """The encoding's bounds: sectors and the carrot's distance in [0, 1],
    its bearing's sine and cosine and the velocity over its limits in
    [-1, 1]; per pedestrian, position in [-1, 1], velocity over v_max
    (unbounded), present in {0, 1}."""
    low = [0.0] * sectors + [0.0, -1.0, -1.0, -1.0, -1.0]
    high = [1.0] * sectors + [1.0] * 5
    for _ in range(pedestrians):
        low += [-1.0, -1.0, -np.inf, -np.inf, 0.0]
        high += [1.0, 1.0, np.inf, np.inf, 1.0]
    return gym.spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


def _action_space() -> gym.spaces.Box:
    # -1 is the dynamic window's lower edge, 1 its upper: every action is
    # feasible.
    return gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


class NavEnv(gym.Env):
    """One robot crossing one room.

    ``scenario``: a preset (``room-10x15``, ``room-25x25``, their ``-blind`` and
    ``-actors`` forms; all in :data:`PRESETS`) or a
    scenario TOML file. ``mode``: ``"train"`` or ``"eval"`` (which seed
    domain episodes come from). ``train_config``: a ``launch train``
    settings file (its ``[encoding]`` and ``[path]`` are used).

    ``reset(seed=e)`` starts episode ``e``; ``reset()`` the next one
    (the first is ``episode``). ``options={"episode": e}`` does the same as
    ``seed=e``. ``info["episode_number"]`` is the episode's number and, after
    a step, ``info["outcome"]`` how it stands (``running``, ``goal``,
    ``collision``, ``timeout``). ``render_mode="rgb_array"`` makes
    :meth:`render` return the current step's frame. ``info["episode"]`` is left to wrappers
    (Gymnasium's ``RecordEpisodeStatistics`` and Stable-Baselines3's
    ``Monitor`` put their episode statistics there). Terminated is a goal or
    a collision; truncated, the step limit.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: str = "room-10x15",
        mode: str = "train",
        train_config: str | None = None,
        episode: int = 0,
        render_mode: str | None = None,
        px_per_m: float = 40.0,
    ):
        super().__init__()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode {render_mode!r}: td3dwa opens no window; take render_mode=\"rgb_array\" "
                "(frames, e.g. for gymnasium.wrappers.RecordVideo), or watch episodes with `launch view`"
            )
        self._env = _native.Env(scenario, mode, train_config, episode)
        self._first = episode
        self._started = False
        self.render_mode = render_mode
        self._px_per_m = float(px_per_m)
        if render_mode == "rgb_array":
            self._env.keep_frames()
        # One frame per control period: a video plays at the robot's pace.
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self._env.dt}
        self.observation_space = _observation_space(self._env.sectors, self._env.encoded_pedestrians)
        self.action_space = _action_space()

    @property
    def native(self) -> _native.Env:
        return self._env

    @property
    def episode(self) -> int:
        return self._env.episode

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        episode = (options or {}).get("episode", seed)
        if episode is None and not self._started:
            episode = self._first
        self._env.reset(None if episode is None else int(episode))
        self._started = True
        return self._env.encoded(), {"episode_number": self._env.episode}

    def _result(self, out):
        reward, terminated, truncated, outcome = out
        info = {"episode_number": self._env.episode, "outcome": outcome}
        return self._env.encoded(), float(reward), terminated, truncated, info

    def step(self, action):
        a = np.asarray(action, dtype=np.float32).reshape(2)
        return self._result(self._env.step((float(a[0]), float(a[1]))))

    def render(self):
        """With ``render_mode="rgb_array"``: the current step as ``launch
        render`` draws it (room, obstacles, start and goal, the robot's path
        and the pedestrians' trails so far, the robot, the pedestrians and
        the LiDAR rays now), an H x W x 3 uint8 array at ``px_per_m`` pixels
        per metre. Without a render mode: ``None``."""
        if self.render_mode is None:
            gym.logger.warn("NavEnv.render: no render_mode was given (take render_mode=\"rgb_array\")")
            return None
        return self._env.frame(self._px_per_m)

    def step_command(self, v: float, w: float):
        """A step with a velocity command (a planner's), not an action."""
        return self._result(self._env.step_command((float(v), float(w))))

    def metrics(self) -> dict[str, Any]:
        """The episode so far as ``launch bench`` counts it."""
        steps, time_s, path_m, clearance, ret, outcome = self._env.metrics()
        return {"outcome": outcome, "steps": steps, "time_s": time_s, "path_m": path_m,
                "min_clearance_m": clearance, "return": ret}

    def observation(self) -> Observation:
        """The raw observation (pose, velocity, goal, ranges,
        pedestrians): what a :class:`Planner` takes."""
        return self._env.observation()


class NavVecEnv(gym.vector.VectorEnv):
    """``num_envs`` environments in one Rust call per step.

    Environment ``i`` runs episodes ``first + i``, ``first + i + n``, ...
    (``reset(seed=s)`` sets ``first = s``). An environment whose episode
    ends is reset in the same step: the observation returned is the next
    episode's, and ``infos["final_obs"]`` (with the mask
    ``infos["_final_obs"]``) holds the ended one's last.
    """

    metadata = {"render_modes": [], "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        scenario: str = "room-10x15",
        mode: str = "train",
        train_config: str | None = None,
        first: int = 0,
        episode: int | None = None,
        render_mode: str | None = None,
    ):
        # ``episode``: :class:`NavEnv`'s name for the first episode, so that
        # ``gymnasium.make_vec`` takes the keywords ``gymnasium.make`` does.
        if episode is not None:
            first = episode
        if render_mode is not None:
            raise ValueError(
                f"render_mode {render_mode!r}: NavVecEnv draws no frames; render one environment, "
                "NavEnv(render_mode=\"rgb_array\") or gymnasium.make(id, render_mode=\"rgb_array\")"
            )
        self.render_mode = None
        self._env = _native.VecEnv(num_envs, scenario, mode, train_config, first)
        self._first = first
        one = _native.Env(scenario, mode, train_config, first)
        self.num_envs = num_envs
        self.single_observation_space = _observation_space(one.sectors, one.encoded_pedestrians)
        self.single_action_space = _action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._first = int(seed)
        self._np_random_seed = seed
        return self._env.reset(self._first), {}

    def step(self, actions):
        a = np.ascontiguousarray(actions, dtype=np.float32).reshape(self.num_envs, 2)
        obs, rewards, terminated, truncated, final = self._env.step(a)
        ended = terminated | truncated
        infos: dict[str, Any] = {}
        if ended.any():
            infos = {"final_obs": final, "_final_obs": ended}
        return obs, rewards, terminated, truncated, infos


def _env_id(preset: str) -> str:
    """``room-10x15-blind`` -> ``td3dwa/Room10x15Blind-v0``."""
    return "td3dwa/" + "".join(part[:1].upper() + part[1:] for part in preset.split("-")) + "-v0"


#: Gymnasium's id of each preset (``gymnasium.make(id)``), to the preset's
#: name. ``td3dwa/Nav-v0`` takes any scenario (``scenario=`` a preset or a
#: TOML file) and is not listed.
ENV_IDS: dict[str, str] = {_env_id(p): p for p in PRESETS}


def _register() -> None:
    """Each preset's id, and ``td3dwa/Nav-v0``, with :class:`NavEnv` as
    the environment and :class:`NavVecEnv` as its vector form. The
    environment ends its own episodes at the scenario's step limit
    (truncated), so no ``TimeLimit`` is added. ``mode``, ``train_config``
    and ``episode`` pass through ``gymnasium.make``'s keywords."""
    for env_id, preset in [*ENV_IDS.items(), ("td3dwa/Nav-v0", "room-10x15")]:
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="td3dwa:NavEnv",
            vector_entry_point="td3dwa:NavVecEnv",
            kwargs={"scenario": preset},
        )


_register()


def bench(
    scenarios: Iterable[str] | None = None,
    planners: Iterable[str] | None = None,
    episodes: int | None = None,
    seed_start: int | None = None,
    weights: str | None = None,
    record: str | None = None,
    jobs: int | None = None,
    extra: Iterable[str] = (),
) -> list[dict[str, Any]]:
    """``launch bench``: one dict per scenario and planner, the fields
    ``launch bench --json`` writes (successes, collisions, timeouts,
    their intervals, times, path lengths, ...). ``jobs``: episodes run at
    the same time (default: every CPU; the figures do not depend on it,
    but planning times measured beside other episodes are the machine's
    share). ``extra``: further ``launch bench`` flags, as on its command
    line."""
    args: list[str] = []
    for s in scenarios or ():
        args += ["--scenario", s]
    if planners is not None:
        args += ["--planners", ",".join(planners)]
    if episodes is not None:
        args += ["--episodes", str(episodes)]
    if seed_start is not None:
        args += ["--seed-start", str(seed_start)]
    if weights is not None:
        args += ["--weights", weights]
    if record is not None:
        args += ["--record", record]
    if jobs is not None:
        args += ["--jobs", str(jobs)]
    args += list(extra)
    return json.loads(_native.bench(args))
