"""The Gymnasium environment over forkctl vehicles: it passes Gymnasium's own checker on
both simulators, vectorizes, seeds, and rewards and ends episodes as documented."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import forkctl.envs  # noqa: F401  (registers the environment)
from forkctl import KNOWN, Situation
from forkctl.envs import ENV_ID, PalletPickupEnv
from forkctl.planning.expert import MPCExpert


@pytest.mark.parametrize("vehicle", ["kinematic", "pybullet"])
def test_check_env_passes(vehicle):
    if vehicle == "pybullet":
        pytest.importorskip("pybullet")
    env = gym.make(ENV_ID, vehicle=vehicle, render_mode="rgb_array", privileged=True)
    check_env(env.unwrapped)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (160, 160, 3) and frame.dtype == np.uint8
    env.close()


def test_make_vec_steps_several_environments():
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", resolution=64)
    observations, _ = envs.reset(seed=0)
    assert observations["image"].shape == (2, 64, 64, 3)
    for _ in range(3):
        observations, rewards, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert rewards.shape == (2,) and observations["twist"].dtype == np.float32
    envs.close()


def test_reset_takes_a_situation_and_seeds_reproducibly():
    env = PalletPickupEnv(privileged=True)
    first, info = env.reset(seed=5, options={"situation": (2.0, -9.0, 10.0)})
    assert info["situation"] == Situation(2.0, -9.0, 10.0)
    assert first["pose"][3:5] == pytest.approx([2.0, -9.0])
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    assert np.array_equal(a["pose"], b["pose"])
    _, info = env.reset(options={"situation": 4})
    assert info["situation"] == KNOWN[4]


def test_non_finite_or_misshapen_actions_are_refused():
    env = PalletPickupEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_the_mpc_expert_driving_through_the_env_succeeds_and_earns_the_bonus():
    env = PalletPickupEnv(noise=False, privileged=True)
    expert = MPCExpert()
    env.reset(seed=0, options={"situation": KNOWN[9]})
    expert.reset()
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        command = expert.act(env.observation)  # forkctl's Observation behind the dict
        _, reward, terminated, truncated, info = env.step([command.speed, command.steer])
        total, steps = total + reward, steps + 1
    assert terminated and info["success"] and info["clean_success"] and info["is_success"]
    assert env.task_description  # LeRobot's evaluator reads it
    # The shaping telescopes to φ(end) − φ(start): the goal lies 9 m from the start, and
    # the expert stops within a few cm of it; then the time penalty and the two bonuses.
    penalty = forkctl.envs.RewardConfig().time_penalty
    assert total == pytest.approx(9.0 - penalty * steps + 15.0, abs=0.1)


def test_a_stalled_truck_is_truncated_at_the_time_limit():
    env = PalletPickupEnv(noise=False, resolution=32)
    env.reset(seed=0)
    steps, truncated, terminated = 0, False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step([0.0, 0.0])
        steps += 1
    assert truncated and not terminated and steps == 600 == env._max_episode_steps
    assert info["outcome"] == "timeout" and not info["success"] and not info["is_success"]


@pytest.mark.parametrize(
    "options, message",
    [
        ({"situation": 999}, "index 999 is outside 0–56"),
        ({"situation": -1}, "index -1 is outside"),
        ({"attempt": 1.5}, "must be an integer ≥ 0"),
        ({"attempt": -2}, "must be an integer ≥ 0"),
    ],
)
def test_reset_options_outside_their_range_are_refused(options, message):
    env = PalletPickupEnv(noise=False, resolution=32)
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options=options)


def test_lerobot_observation_keys_carry_the_same_observation():
    """``observation_keys="lerobot"``: ``pixels`` is the image, ``agent_pos`` the twist then
    the poses; the checker passes, and both layouts see the same run."""
    ours = PalletPickupEnv(privileged=True, resolution=64)
    theirs = PalletPickupEnv(privileged=True, resolution=64, observation_keys="lerobot")
    check_env(theirs, skip_render_check=True)
    a, _ = ours.reset(seed=3, options={"situation": 5})
    b, _ = theirs.reset(seed=3, options={"situation": 5})
    for _ in range(5):
        assert np.array_equal(a["image"], b["pixels"])
        assert np.array_equal(np.concatenate([a["twist"], a["pose"]]), b["agent_pos"])
        a, *_ = ours.step([0.5, 0.2])
        b, *_ = theirs.step([0.5, 0.2])
    with pytest.raises(ValueError, match="observation_keys must be one of forkctl, lerobot"):
        PalletPickupEnv(observation_keys="pusht")


@pytest.mark.parametrize("use_async_envs", [False, True])
def test_make_env_is_lerobots_envhub_entry_point(use_async_envs):
    """LeRobot's EnvHub calls ``make_env(n_envs, use_async_envs)`` and reads a vector env
    with ``pixels``/``agent_pos``, ``is_success``, ``_max_episode_steps`` and
    ``task_description``."""
    envs = forkctl.envs.make_env(2, use_async_envs, resolution=32)
    expected = gym.vector.AsyncVectorEnv if use_async_envs else gym.vector.SyncVectorEnv
    assert isinstance(envs, expected) and envs.num_envs == 2
    observations, _ = envs.reset(seed=0)
    assert set(observations) == {"pixels", "agent_pos"}
    assert observations["pixels"].shape == (2, 32, 32, 3)
    _, _, _, _, info = envs.step(envs.action_space.sample())
    assert list(info["is_success"]) == [False, False]
    steps = envs.get_attr("_max_episode_steps")
    tasks = envs.get_attr("task_description")
    assert list(steps) == [600, 600] and "pallet" in tasks[0]
    envs.close()


def _expert_actions(experts, envs):
    """The MPC experts' commands for each lane of a sync vector environment of the single
    environment (privileged), as an action batch."""
    commands = [expert.act(env.unwrapped.observation) for expert, env in zip(experts, envs.envs)]
    return np.array([[c.speed, c.steer] for c in commands], dtype=np.float32)


def test_the_vector_entry_point_is_the_single_environment_lane_by_lane():
    """``vector_entry_point`` against Gymnasium's own sync vectorization of the single
    environment: the same observations, rewards, ends and info, across autoresets."""
    options = dict(privileged=True, situations="unknown-both")
    sync = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", resolution=32, **options)
    vector = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **options)
    assert isinstance(vector, forkctl.envs.PalletPickupVectorEnv)
    assert vector.metadata["autoreset_mode"] is gym.vector.AutoresetMode.NEXT_STEP
    assert sync.metadata["autoreset_mode"] is gym.vector.AutoresetMode.NEXT_STEP
    expected, _ = sync.reset(seed=7)
    got, info = vector.reset(seed=7)
    assert list(info["situation"]) == [env.unwrapped.situation for env in sync.envs]
    experts = [MPCExpert(style_seed=0), MPCExpert(style_seed=0)]
    for expert in experts:
        expert.reset()
    successes = 0
    for _ in range(520):
        assert vector.observation_space.contains(got)
        np.testing.assert_allclose(got["pose"], expected["pose"], atol=1e-5)
        np.testing.assert_allclose(got["twist"], expected["twist"], atol=1e-6)
        actions = _expert_actions(experts, sync)
        expected, rewards, terminated, truncated, expected_info = sync.step(actions)
        got, got_rewards, got_terminated, got_truncated, info = vector.step(actions)
        np.testing.assert_allclose(got_rewards, rewards, atol=1e-6)
        np.testing.assert_array_equal(got_terminated, terminated)
        np.testing.assert_array_equal(got_truncated, truncated)
        np.testing.assert_array_equal(info["is_success"], expected_info["is_success"])
        for lane in np.flatnonzero(terminated | truncated):
            assert info["outcome"][lane] == expected_info["outcome"][lane]
            assert info["clean_success"][lane] == expected_info["clean_success"][lane]
            successes += bool(info["is_success"][lane])
            experts[lane].reset()
    assert successes >= 3  # each lane ran through at least one autoreset to a second pick-up
    sync.close()


def test_same_step_autoreset_hands_back_the_last_observation():
    vector = forkctl.envs.PalletPickupVectorEnv(
        3, images=False, privileged=True, autoreset_mode="SameStep", noise=False
    )
    assert vector.metadata["autoreset_mode"] is gym.vector.AutoresetMode.SAME_STEP
    vector.reset(seed=1)
    reverse = np.tile(np.array([-1.0, 0.0], np.float32), (3, 1))
    for _ in range(200):  # reversing away from the pallet leaves the workspace
        observation, rewards, terminated, truncated, info = vector.step(reverse)
        if terminated.any():
            break
    assert terminated.all() and list(info["outcome"]) == ["out_of_workspace"] * 3
    assert (info["final_obs"]["pose"][:, 1] > 4.9).all()  # left through the far edge
    np.testing.assert_allclose(observation["pose"][:, :2], 0.0, atol=1e-12)  # started afresh
    assert (rewards < -4.0).all() and info["_final_info"].all()


def test_the_vector_environment_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match="kinematic"):
        forkctl.envs.PalletPickupVectorEnv(2, vehicle="pybullet")
    with pytest.raises(ValueError, match="NEXT_STEP or SAME_STEP"):
        forkctl.envs.PalletPickupVectorEnv(2, autoreset_mode="Disabled")
    vector = forkctl.envs.PalletPickupVectorEnv(2, images=True, resolution=32)
    observation, _ = vector.reset(seed=0)
    assert observation["image"].shape == (2, 32, 32, 3)
    with pytest.raises(ValueError, match="finite"):
        vector.step(np.array([[np.nan, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="options"):
        vector.reset(options={"situation": 3})


def test_near_starts_put_the_truck_on_the_pallets_axis_and_zero_keeps_the_protocol():
    from forkctl.world.success import relative_poses

    near = forkctl.envs.PalletPickupVectorEnv(64, images=False, privileged=True, near_starts=1.0)
    observation, _ = near.reset(seed=3)
    relative = relative_poses(observation["pose"][:, :3], observation["pose"][:, 3:])
    assert np.all((relative[:, 0] >= -4.6) & (relative[:, 0] <= -2.2))
    assert np.abs(relative[:, 1]).max() < 0.5 and np.abs(relative[:, 1]).std() > 0.03
    protocol = forkctl.envs.PalletPickupVectorEnv(4, images=False, privileged=True)
    observation, _ = protocol.reset(seed=3)
    np.testing.assert_allclose(observation["pose"][:, :2], 0.0, atol=0.1)  # the start pose
    with pytest.raises(ValueError, match="near_starts"):
        forkctl.envs.PalletPickupVectorEnv(2, near_starts=1.5)
