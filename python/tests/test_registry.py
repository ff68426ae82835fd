"""The environments as Gymnasium's registry gives them: gymnasium.make and
gymnasium.make_vec by id, and the info keys that Gymnasium's own wrappers
(and Stable-Baselines3's Monitor) write beside ours."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import RecordEpisodeStatistics

import td3dwa
from conftest import ROOT


def test_every_preset_has_an_id():
    assert sorted(td3dwa.ENV_IDS.values()) == sorted(td3dwa.PRESETS)
    assert td3dwa.ENV_IDS["td3dwa/Room10x15-v0"] == "room-10x15"
    assert td3dwa.ENV_IDS["td3dwa/Room25x25Blind-v0"] == "room-25x25-blind"
    assert td3dwa.ENV_IDS["td3dwa/Room10x15Actors-v0"] == "room-10x15-actors"
    for env_id in [*td3dwa.ENV_IDS, "td3dwa/Nav-v0"]:
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id", sorted(td3dwa.ENV_IDS))
def test_make_gives_the_preset_and_gymnasiums_check_passes(env_id):
    env = gym.make(env_id)
    preset = td3dwa.ENV_IDS[env_id]
    assert env.unwrapped.native.scenario == preset
    got, _ = env.reset(seed=3)
    want, _ = td3dwa.NavEnv(preset).reset(seed=3)
    np.testing.assert_array_equal(got, want)
    check_env(env.unwrapped, skip_render_check=True)


def test_make_passes_mode_train_config_and_scenario_files_on():
    evaluated, _ = gym.make("td3dwa/Room10x15-v0", mode="eval").reset(seed=5)
    np.testing.assert_array_equal(evaluated, td3dwa.NavEnv("room-10x15", mode="eval").reset(seed=5)[0])
    trained, _ = gym.make("td3dwa/Room10x15-v0").reset(seed=5)
    assert not np.array_equal(evaluated, trained)

    # An encoding with the four nearest pedestrians: five numbers more each.
    config = str(ROOT / "launch" / "train" / "td3.toml")
    env = gym.make("td3dwa/Room10x15-v0", train_config=config)
    assert env.observation_space.shape == td3dwa.NavEnv("room-10x15", train_config=config).observation_space.shape
    plain = gym.make("td3dwa/Room10x15-v0").observation_space.shape
    assert env.observation_space.shape[0] == plain[0] + 4 * 5

    scenario = sorted((ROOT / "launch" / "scenarios").glob("*.toml"))[0]
    env = gym.make("td3dwa/Nav-v0", scenario=str(scenario))
    np.testing.assert_array_equal(env.reset(seed=1)[0], td3dwa.NavEnv(str(scenario)).reset(seed=1)[0])
    with pytest.raises(ValueError, match="no-such-room"):
        gym.make("td3dwa/Nav-v0", scenario="no-such-room")


def test_make_vec_builds_the_vector_env():
    envs = gym.make_vec("td3dwa/Room25x25-v0", num_envs=3)
    assert isinstance(envs.unwrapped, td3dwa.NavVecEnv)
    obs, _ = envs.reset(seed=4)
    assert obs.shape == (3, *envs.single_observation_space.shape)
    for i in range(3):
        np.testing.assert_array_equal(obs[i], td3dwa.NavEnv("room-25x25").reset(seed=4 + i)[0])
    obs, rewards, terminated, truncated, _ = envs.step(np.zeros((3, 2), np.float32))
    assert obs.shape[0] == rewards.shape[0] == terminated.shape[0] == truncated.shape[0] == 3
    # make's keywords, episode included, reach the vector env too.
    envs = gym.make_vec("td3dwa/Room25x25-v0", num_envs=2, mode="eval", episode=7)
    obs, _ = envs.reset()
    np.testing.assert_array_equal(obs[1], td3dwa.NavEnv("room-25x25", mode="eval").reset(seed=8)[0])


def test_episode_statistics_go_under_episode_beside_our_number():
    """Gymnasium's RecordEpisodeStatistics writes info["episode"] as a dict
    of return, length and time at an episode's end, as Stable-Baselines3's
    Monitor does; our episode number is info["episode_number"]."""
    env = RecordEpisodeStatistics(gym.make("td3dwa/Room10x15-v0"))
    _, info = env.reset(seed=2)
    assert info["episode_number"] == 2 and "episode" not in info
    total, steps = 0.0, 0
    while True:
        _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        total += reward
        steps += 1
        assert info["episode_number"] == 2
        if terminated or truncated:
            break
    stats = info["episode"]
    assert set(stats) >= {"r", "l", "t"}
    assert int(stats["l"]) == steps
    assert float(stats["r"]) == pytest.approx(total, rel=1e-5)
