"""forkctl's pallet pick-up as a Gymnasium environment, over any forkctl vehicle.

Importing this module registers ``forkctl/PalletPickup-v0``::

    import gymnasium as gym
    import forkctl.envs  # noqa: F401  (registers the environment)

    env = gym.make("forkctl/PalletPickup-v0", vehicle="pybullet", situations="known")
    observation, info = env.reset(seed=0)
    observation, reward, terminated, truncated, info = env.step(env.action_space.sample())

(``gym.make("forkctl.envs:forkctl/PalletPickup-v0")`` imports it for you.) Vectorized:
``gym.make_vec("forkctl/PalletPickup-v0", num_envs=4, vectorization_mode="async")``;
for LeRobot, ``make_env(n_envs, use_async_envs)`` (its EnvHub entry point) gives the vector
environment with LeRobot's observation keys (``pixels``, ``agent_pos``).

Spaces:

- action: ``Box(-1, 1, (2,), float32)``, the normalized ``Command`` ``(speed, steer)``;
  the vehicle's controller layer clips, as it does for any policy; a non-finite action
  raises ``ValueError``.
- observation: ``Dict(image=Box(0, 255, (R, R, 3), uint8), twist=Box(-10, 10, (2,),
  float32))``, the top view and the measured ``(forward m/s, yaw rate rad/s)``; with
  ``privileged=True`` also ``pose``, ``(6,) float32``: truck ``x, y, yaw`` and pallet
  ``x, y, yaw`` in the world frame (m, rad), what the MPC expert sees.

An episode is one run of the protocol: ``reset(seed, options={"situation": s})`` places
the pallet at ``s`` (a ``Situation``, an ``(x, y, yaw_deg)`` tuple or an index into
``situations``), or at one drawn from ``situations`` with the environment's generator;
the vehicle's seed (start perturbation, noise) is drawn from it too, or taken from
``options={"attempt": k}``. ``terminated`` is set on success, collision or leaving the
workspace, ``truncated`` on the vehicle's time limit (60 s).

Reward, shaped by a potential (Ng et al., 1999, so the optimal policy is unchanged):
``φ(s) = −(d + 0.5·|ψ|)``, with ``ψ`` the heading error to the pallet's axis (rad) and
``d`` the length (m) of the front axle's way to the pose at full insertion (tips 1.10 m
past the entry face, on the pallet's axis) through the approach point on that axis 1.6 m
before it (tips 0.5 m before the face): straight to the approach point, then along the
axis; past the approach line, along the axis plus the lateral offset, plus the way back
out to that line for a truck off the axis (a Gaussian of 0.15 m in the lateral offset);
past that line the lateral offset and the heading error weigh more the deeper the truck
is, up to 5× at the goal. A straight line to the goal would run through the pallet, and
a truck beside it would have nothing to gain by backing off to line up. Each step gives
``φ(s′) − φ(s) − 0.02``, and the last step adds ``+10`` for a success, ``+5`` more for a
clean one, ``−5`` for leaving the workspace; a collision costs nothing more than what it
forgoes (a penalty teaches a learner to stop short of the pallet rather than risk the
tines). ``info`` carries ``outcome``, ``success``, ``clean_success`` and
``contact_area`` (m², ``None`` where not sensed) on the last step, and always
``situation`` and ``is_success`` (the Gymnasium and LeRobot convention, the same as
``success``, ``False`` before the last step). ``task_description`` and
``_max_episode_steps`` (the vehicle's time limit in steps) are there for LeRobot's
evaluator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from forkctl.interface import capability
from forkctl.kinematics.params import ForkliftParams
from forkctl.sim.batch import OUTCOMES, BatchKinematicSim, BatchObservation
from forkctl.sim.registry import vehicle_factory
from forkctl.types import (
    CONTROL_RATE_HZ,
    IMAGE_RESOLUTION,
    Command,
    Observation,
    Outcome,
    Pose2D,
)
from forkctl.world.pallet import EuroPallet
from forkctl.world.situations import DOMAIN, GRIDS, Situation
from forkctl.world.success import full_insertion_x, relative_poses

_OUT_CODE = OUTCOMES.index(Outcome.OUT_OF_WORKSPACE)
_COLLISION_CODE = OUTCOMES.index(Outcome.COLLISION)
_TIMEOUT_CODE = OUTCOMES.index(Outcome.TIMEOUT)

ENV_ID = "forkctl/PalletPickup-v0"
OBSERVATION_KEYS = ("forkctl", "lerobot")
"""The observation's layouts: forkctl's own (``image``, ``twist``, ``pose``), or LeRobot's
(``pixels``: the image; ``agent_pos``: the twist, then the poses with ``privileged``)."""
TWIST_BOUND = 10.0
"""Bound of the twist's space, m/s and rad/s (the truck reaches 1.6 m/s and 1 rad/s)."""
POSE_BOUND = 1000.0
"""Bound of the poses' space, m and rad (the workspace is 24 m × 23 m)."""


@dataclass(frozen=True)
class RewardConfig:
    """The shaped reward's terms (see the module docstring)."""

    heading_weight: float = 0.5
    time_penalty: float = 0.02
    success_bonus: float = 10.0
    clean_bonus: float = 5.0
    failure_penalty: float = 5.0
    """Leaving the workspace."""
    collision_penalty: float = 0.0
    """A collision: nothing beyond what it forgoes (the rest of the way and the bonuses).
    A penalty here teaches a learner to stop short of the pallet rather than risk it."""
    depth_margin: float = 0.05
    """The goal's insertion depth beyond ``MIN_INSERTION_DEPTH``, m."""
    approach: float = 1.6
    """The approach point's distance before the goal on the pallet's axis, m."""
    corridor: float = 0.15
    """Lateral scale of the corridor along the axis past the approach point, m."""
    alignment: float = 4.0
    """How much more the lateral offset and the heading error weigh at the goal than at
    the approach line (growing linearly in between)."""


def goal_x(params: ForkliftParams, pallet: EuroPallet, reward: RewardConfig) -> float:
    """The front axle's x in the pallet frame at full insertion (the potential's goal), m."""
    return full_insertion_x(params, pallet, reward.depth_margin)


def potential(trucks: np.ndarray, pallets: np.ndarray, goal: float, reward: RewardConfig):
    """The shaping potential ``−(d + w·|ψ|)`` of trucks ``(..., 3)`` at pallets ``(..., 3)``
    (``x, y, yaw``, world frame): ``d`` the length of the front axle's way to the goal on
    the pallet's axis through the approach point before it, ``ψ`` the heading error."""
    along, lateral, heading = np.moveaxis(relative_poses(trucks, pallets), -1, 0)
    entry = goal - reward.approach
    before = np.hypot(along - entry, lateral) + reward.approach
    # Past the approach point the way leads along the axis; off the axis (beyond the
    # corridor's width) it leads back out to the approach line first.
    detour = 1.0 - np.exp(-((lateral / reward.corridor) ** 2))
    # Past the approach line, lateral offset and heading error weigh more the deeper in.
    depth = np.clip((along - entry) / reward.approach, 0.0, 1.0)
    lateral_weight = 1.0 + reward.alignment * depth
    heading_weight = reward.heading_weight * (1.0 + reward.alignment * depth)
    past = np.abs(goal - along) + lateral_weight * np.abs(lateral)
    past += 2.0 * detour * (along - entry)
    way = np.where(along <= entry, before, past)
    weight = np.where(along <= entry, reward.heading_weight, heading_weight)
    return -(way + weight * np.abs(heading))


def end_reward(success, clean, left, collided, reward: RewardConfig):
    """What the step that ends a run adds (bools, or arrays of them for many lanes)."""
    bonus = reward.success_bonus * success + reward.clean_bonus * clean
    return bonus - reward.failure_penalty * left - reward.collision_penalty * collided


class PalletPickupEnv(gym.Env):
    """Pick up a Euro pallet: a Gymnasium environment over a forkctl vehicle.

    Args:
        vehicle: a registered vehicle name (``kinematic``, ``pybullet``), a
            ``module:factory`` string, or a callable returning a ``Vehicle``.
        situations: a grid name (``known``, ``unknown-position``, ``unknown-both``),
            ``domain`` (a fresh uniform draw from the documented domain each episode), or
            a sequence of ``Situation``.
        render_mode: ``None`` or ``"rgb_array"`` (the top view).
        privileged: add the true poses (``pose``) to the observation.
        noise: the vehicle's seeded noise and start perturbation.
        resolution: the image side, px.
        vehicle_options: further keyword arguments of the vehicle's factory (e.g.
            ``{"camera": "mast"}`` for ``pybullet``).
        reward: the shaped reward's terms.
        observation_keys: ``"forkctl"`` (``image``, ``twist``, ``pose``) or ``"lerobot"``
            (``pixels`` and ``agent_pos``, the keys LeRobot's environments use).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_RATE_HZ}
    task_description = "Drive the forklift's tines into the pallet's pockets."
    """What LeRobot's evaluator and language-conditioned policies read as the task."""

    def __init__(
        self,
        vehicle: str | Callable = "kinematic",
        situations: str | Sequence[Situation] = "known",
        render_mode: str | None = None,
        privileged: bool = False,
        noise: bool = True,
        resolution: int = IMAGE_RESOLUTION,
        vehicle_options: dict | None = None,
        reward: RewardConfig = RewardConfig(),
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        observation_keys: str = "forkctl",
    ) -> None:
        _check_modes(render_mode, observation_keys)
        self.observation_keys = observation_keys
        self.situations = _situations(situations)
        if isinstance(vehicle, str):
            factory = vehicle_factory(vehicle, noise=noise, render=True, resolution=resolution)
        else:
            factory = vehicle
        if vehicle_options:
            factory = partial(factory, **vehicle_options)
        self.vehicle = factory()
        period = float(capability(self.vehicle, "control_period"))
        timeout = float(capability(self.vehicle, "timeout"))
        self._max_episode_steps = int(math.ceil(timeout / period - 1e-9))
        """The vehicle's time limit in steps (where frameworks such as LeRobot look for
        an episode's length); the vehicle truncates the episode there itself."""
        self.render_mode = render_mode
        self.privileged = privileged
        self.reward_config = reward
        self.params, self.pallet = params, pallet
        self._goal_x = goal_x(params, pallet, reward)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = _observation_space(resolution, privileged, observation_keys)
        self.observation: Observation | None = None
        """The vehicle's last ``Observation`` (forkctl's own type, privileged part included):
        what a forkctl ``Policy`` driving through this environment reads."""
        self.situation: Situation | None = None

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        self.situation = self._situation(options.get("situation"))
        attempt = options.get("attempt")
        if attempt is not None and (
            not isinstance(attempt, (int, np.integer)) or isinstance(attempt, bool) or attempt < 0
        ):
            raise ValueError(f"options['attempt'] must be an integer ≥ 0, got {attempt!r}")
        vehicle_seed = int(self.np_random.integers(2**31)) if attempt is None else int(attempt)
        self.observation = self.vehicle.reset(self.situation, seed=vehicle_seed)
        self._potential = self._potential_of(self.observation)
        return self._encode(self.observation), {"situation": self.situation, "seed": vehicle_seed}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,):
            raise ValueError(f"the action is (speed, steer), got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"the action must be finite, got {action.tolist()}")
        result = self.vehicle.step(Command(float(action[0]), float(action[1])))
        self.observation = result.observation
        potential = self._potential_of(result.observation)
        config = self.reward_config
        reward = potential - self._potential - config.time_penalty
        self._potential = potential
        info: dict = {"situation": self.situation, "is_success": False}
        terminated = truncated = False
        if result.done:
            success = result.outcome is Outcome.SUCCESS
            clean = success and result.contact_area == 0.0
            left = result.outcome is Outcome.OUT_OF_WORKSPACE
            reward += end_reward(success, clean, left, result.outcome is Outcome.COLLISION, config)
            truncated = result.outcome is Outcome.TIMEOUT
            terminated = not truncated
            info.update(
                outcome=result.outcome.value,
                is_success=success,
                success=success,
                clean_success=clean,
                contact_area=result.contact_area,
            )
        return self._encode(result.observation), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array" and self.observation is not None:
            return self.observation.image.copy()
        return None

    def close(self) -> None:
        close = capability(self.vehicle, "close")
        if callable(close):
            close()

    # -- internals -----------------------------------------------------------------------------
    def _situation(self, choice) -> Situation:
        if isinstance(choice, Situation):
            return choice
        if isinstance(choice, (int, np.integer)):
            if self.situations is None:
                raise ValueError("an index needs a grid or a list of situations, not 'domain'")
            if not 0 <= choice < len(self.situations):
                raise ValueError(
                    f"options['situation'] index {choice} is outside 0–{len(self.situations) - 1}"
                )
            return self.situations[int(choice)]
        if choice is not None:
            return Situation(*map(float, choice))
        return _draw_situation(self.situations, self.np_random)

    def _potential_of(self, observation: Observation) -> float:
        privileged = observation.privileged
        if privileged is None:  # a vehicle that cannot know the poses: no shaping
            return 0.0
        truck, pallet = privileged.truck.as_array(), privileged.pallet.as_array()
        return float(potential(truck, pallet, self._goal_x, self.reward_config))

    def _encode(self, observation: Observation) -> dict:
        twist = observation.twist
        pose = None
        if self.privileged:
            privileged = observation.privileged
            pose = np.full(6, np.nan, dtype=np.float32)  # a vehicle that cannot know them
            if privileged is not None:
                pose[:3] = privileged.truck.as_array()
                pose[3:] = privileged.pallet.as_array()
        twist = np.array([twist.linear, twist.angular], dtype=np.float32)
        return _encode(observation.image, twist, pose, self.observation_keys)


def _encode(image, twist, pose, keys: str) -> dict:
    """The observation dictionary of one environment or (arrays with the lanes first) of
    a vector environment; ``image`` or ``pose`` ``None`` where the space has none."""
    encoded = {} if image is None else {"image": image}
    encoded["twist"] = twist
    if pose is not None:
        encoded["pose"] = pose
    if keys == "lerobot":  # the image as pixels, the rest as the agent's state
        state = np.concatenate([twist, *([] if pose is None else [pose])], axis=-1)
        return {**({} if image is None else {"pixels": image}), "agent_pos": state}
    return encoded


def _observation_space(
    resolution: int, privileged: bool, keys: str, images: bool = True
) -> spaces.Dict:
    observation = {}
    if images:
        observation["image"] = spaces.Box(0, 255, (resolution, resolution, 3), np.uint8)
    observation["twist"] = spaces.Box(-TWIST_BOUND, TWIST_BOUND, (2,), np.float32)
    if privileged:
        observation["pose"] = spaces.Box(-POSE_BOUND, POSE_BOUND, (6,), np.float32)
    if keys == "lerobot":
        low = np.concatenate([s.low for k, s in observation.items() if k != "image"])
        high = np.concatenate([s.high for k, s in observation.items() if k != "image"])
        state = spaces.Box(low, high, low.shape, np.float32)
        observation = {**({"pixels": observation["image"]} if images else {}), "agent_pos": state}
    return spaces.Dict(observation)


def _check_modes(render_mode, observation_keys) -> None:
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
    if observation_keys not in OBSERVATION_KEYS:
        raise ValueError(
            f"observation_keys must be one of {', '.join(OBSERVATION_KEYS)}, got "
            f"{observation_keys!r}"
        )


def _situations(situations) -> tuple[Situation, ...] | None:
    """A grid name, ``domain`` (``None``: drawn afresh each episode) or a sequence."""
    if isinstance(situations, str):
        if situations != "domain" and situations not in GRIDS:
            raise ValueError(
                f"situations must be one of {sorted(GRIDS)}, 'domain' or a sequence of "
                f"Situation, got {situations!r}"
            )
        return None if situations == "domain" else GRIDS[situations]
    chosen = tuple(situations)
    if not chosen or not all(isinstance(s, Situation) for s in chosen):
        raise ValueError("situations must be a non-empty sequence of Situation")
    return chosen


def _draw_situation(situations, rng: np.random.Generator) -> Situation:
    if situations is None:
        return DOMAIN.sample(1, seed=int(rng.integers(2**31)))[0]
    return situations[int(rng.integers(len(situations)))]


class PalletPickupVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` pallet pick-ups on one ``BatchKinematicSim``: lane ``i`` is
    ``PalletPickupEnv`` over the kinematic simulator, reset with seed ``seed + i``.

    ``gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point")`` builds it;
    the observations, rewards and info are the single environment's, batched as
    Gymnasium's vector environments batch them (info: an array per key and a ``_key``
    mask of the lanes it holds for). Episodes reset on the next step after they end
    (``AutoresetMode.NEXT_STEP``, Gymnasium's default: that step's action is ignored, its
    reward is 0), or in the same step with ``autoreset_mode=AutoresetMode.SAME_STEP``
    (the last observation and info are then in ``info["final_obs"]`` and
    ``info["final_info"]``).

    Args:
        num_envs: how many lanes.
        situations, render_mode, privileged, noise, resolution, reward, params, pallet,
        observation_keys: as ``PalletPickupEnv``'s.
        images: whether the observation carries the top view (``False``: no ``image`` key,
            and no drawing: what a policy on the poses needs).
        autoreset_mode: ``NEXT_STEP`` or ``SAME_STEP``.
        near_starts: the share of episodes that start on the pallet's axis before it (the
            front axle 2.2–4.6 m before the pallet's centre, lateral offset and heading
            error normal with 0.1 m and 0.1 rad): a training aid that lets a learner meet
            the last metres early; 0 (the default) is the protocol's start.
        vehicle: ``"kinematic"`` (the batch simulates that vehicle; other vehicles
            vectorize with ``vectorization_mode="sync"`` or ``"async"``).
        backend: the batch's (``BatchKinematicSim``'s): ``"auto"``, ``"numpy"`` or
            ``"numba"``. The compiled step is built on the first step, about 20 seconds
            the first time after an install (numba caches it on disk); call
            ``forkctl.sim.batch.compile_step()`` to have it built, with a line saying so,
            beforehand.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": CONTROL_RATE_HZ,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }
    task_description = PalletPickupEnv.task_description

    def __init__(
        self,
        num_envs: int = 1,
        situations: str | Sequence[Situation] = "known",
        render_mode: str | None = None,
        privileged: bool = False,
        noise: bool = True,
        resolution: int = IMAGE_RESOLUTION,
        images: bool = True,
        reward: RewardConfig = RewardConfig(),
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        observation_keys: str = "forkctl",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        vehicle: str = "kinematic",
        near_starts: float = 0.0,
        backend: str = "auto",
    ) -> None:
        _check_modes(render_mode, observation_keys)
        if vehicle != "kinematic":
            raise ValueError(
                f"the vector entry point simulates the kinematic truck, not {vehicle!r}: "
                "vectorize other vehicles with vectorization_mode='sync' or 'async'"
            )
        autoreset_mode = AutoresetMode(autoreset_mode)
        if autoreset_mode is AutoresetMode.DISABLED:
            raise ValueError("autoreset_mode must be NEXT_STEP or SAME_STEP")
        self.metadata = {**self.metadata, "autoreset_mode": autoreset_mode}
        if not 0.0 <= near_starts <= 1.0:
            raise ValueError(f"near_starts must be in [0, 1], got {near_starts!r}")
        self.near_starts = near_starts
        self.situations = _situations(situations)
        self.batch = BatchKinematicSim(
            num_envs, params, pallet, noise, render=images, resolution=resolution, backend=backend
        )
        self.num_envs = self.batch.lanes
        self.render_mode, self.privileged, self.images = render_mode, privileged, images
        self.observation_keys, self.reward_config = observation_keys, reward
        self._goal_x = goal_x(params, pallet, reward)
        self._max_episode_steps = self.batch.max_steps
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.single_observation_space = _observation_space(
            resolution, privileged, observation_keys, images
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._potentials = np.zeros(self.num_envs)
        self._pending = np.zeros(self.num_envs, dtype=bool)  # ended, reset on the next step
        self._observation = None

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        """Start every lane afresh; ``seed`` (an int: lane ``i`` gets ``seed + i``, or one
        per lane) seeds each lane's draws of situation and attempt."""
        if options:
            raise ValueError(f"the vector environment takes no reset options, got {options}")
        if seed is not None:
            seeds = (
                [int(seed) + i for i in range(self.num_envs)]
                if isinstance(seed, (int, np.integer))
                else [int(x) for x in seed]
            )
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset: {self.num_envs} lanes need as many seeds, got {seed}")
            self._rngs = [seeding.np_random(x)[0] for x in seeds]
        observation, info = self._start(np.arange(self.num_envs))
        self._pending[:] = False
        return self._encode(observation), info

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        if actions.shape[1] != 2:
            raise ValueError(f"the actions are (speed, steer) per lane, got {actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError("the actions must be finite")
        n, config = self.num_envs, self.reward_config
        restarting = self._pending.copy()
        result = self.batch.step(actions)  # lanes that ended before stay put
        observation = result.observation
        potentials = potential(observation.trucks, observation.pallets, self._goal_x, config)
        rewards = potentials - self._potentials - config.time_penalty
        ended = result.ended
        success = result.success & ended
        clean = success & (result.contact_area == 0.0)
        left = (result.outcomes == _OUT_CODE) & ended
        collided = (result.outcomes == _COLLISION_CODE) & ended
        rewards += end_reward(success, clean, left, collided, config)
        truncated = ended & (result.outcomes == _TIMEOUT_CODE)
        terminated = ended & ~truncated
        self._potentials = potentials
        info = {
            "is_success": success,
            "_is_success": np.ones(n, dtype=bool),
            "situation": np.array(self.batch.situations + [None], dtype=object)[:-1],
            "_situation": np.ones(n, dtype=bool),
        }
        if ended.any():
            info["outcome"] = np.array([o.value for o in (OUTCOMES[c] for c in result.outcomes)])
            info["success"], info["clean_success"] = success, clean
            info["contact_area"] = result.contact_area.copy()
            for key in ("outcome", "success", "clean_success", "contact_area"):
                info["_" + key] = ended.copy()
        if self.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP:
            if ended.any():
                info["final_obs"] = self._encode(observation)
                info["final_info"] = dict(info)
                info["_final_obs"] = info["_final_info"] = ended.copy()
                observation, started = self._start(np.flatnonzero(ended))
                info.update(started)
        else:
            rewards[restarting] = 0.0
            terminated[restarting] = truncated[restarting] = False
            if restarting.any():
                observation, started = self._start(np.flatnonzero(restarting))
                info.update(started)
            self._pending = ended
        return self._encode(observation), rewards, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array" and self.images and self._observation is not None:
            return self._observation.images.copy()
        return None

    def _start(self, lanes: np.ndarray) -> tuple[BatchObservation, dict]:
        """Reset ``lanes``, each drawing its situation and attempt from its own generator as
        ``PalletPickupEnv.reset`` does; every lane's observation, and the reset info."""
        situations, seeds, starts = [], [], []
        for lane in lanes.tolist():
            rng = self._rngs[lane]
            situations.append(_draw_situation(self.situations, rng))
            seeds.append(int(rng.integers(2**31)))
            near = self.near_starts and rng.random() < self.near_starts
            starts.append(_near_start(situations[-1], rng) if near else None)
        observation = self.batch.reset(situations, seeds, lanes, starts)
        self._potentials[lanes] = potential(
            observation.trucks[lanes], observation.pallets[lanes], self._goal_x, self.reward_config
        )
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[lanes] = True
        return (
            observation,
            {  # every lane has a situation; the seeds are the new lanes'
                "situation": np.array(self.batch.situations + [None], dtype=object)[:-1],
                "_situation": np.ones(self.num_envs, dtype=bool),
                "seed": self.batch.seeds.copy(),
                "_seed": mask,
            },
        )

    def _encode(self, observation: BatchObservation) -> dict:
        self._observation = observation
        image = observation.images if self.images else None
        pose = None
        if self.privileged:
            pose = np.concatenate([observation.trucks, observation.pallets], axis=1)
            pose = pose.astype(np.float32)
        twist = observation.twists.astype(np.float32)
        return _encode(image, twist, pose, self.observation_keys)


def _near_start(situation: Situation, rng: np.random.Generator) -> Pose2D:
    """A start on the pallet's axis before it (``PalletPickupVectorEnv``'s ``near_starts``)."""
    along, lateral, heading = rng.uniform(-4.6, -2.2), *(0.1 * rng.standard_normal(2))
    pallet = situation.pallet_pose
    x, y = pallet.to_world(along, lateral)
    return Pose2D(x, y, pallet.yaw + heading)


def make_env(n_envs: int = 1, use_async_envs: bool = False, **options) -> gym.vector.VectorEnv:
    """LeRobot's EnvHub entry point: ``n_envs`` environments as one vector environment
    (subprocesses with ``use_async_envs``), with LeRobot's observation keys unless
    ``options`` say otherwise; ``options`` are ``PalletPickupEnv``'s."""
    options.setdefault("observation_keys", "lerobot")
    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer ≥ 1, got {n_envs!r}")
    many = use_async_envs and n_envs > 1
    vector = gym.vector.AsyncVectorEnv if many else gym.vector.SyncVectorEnv
    return vector([partial(PalletPickupEnv, **options) for _ in range(n_envs)])


def register() -> None:
    """Register ``forkctl/PalletPickup-v0`` with Gymnasium (done on import; idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="forkctl.envs:PalletPickupEnv",
            vector_entry_point="forkctl.envs:PalletPickupVectorEnv",
        )


register()
