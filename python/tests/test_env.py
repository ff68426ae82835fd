"""The Gymnasium environments against the Rust ones."""

import subprocess

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import td3dwa
from conftest import read_recording

# The recordings round lengths to the millimetre (and rewards to 1e-3):
# a value read back lies within half of that of the one computed.
MM = 0.0005 + 1e-6


from conftest import ROOT

PRESETS = td3dwa.PRESETS


def test_every_preset_is_listed():
    assert len(PRESETS) == 6 and len(set(PRESETS)) == 6
    for name in ("room-10x15", "room-25x25-blind", "room-10x15-actors", "room-25x25-actors"):
        assert name in PRESETS
FILES = sorted(str(p) for p in (ROOT / "launch" / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("scenario", PRESETS + FILES)
def test_gymnasiums_own_check_passes(scenario):
    check_env(td3dwa.NavEnv(scenario), skip_render_check=True)
    check_env(td3dwa.NavEnv(scenario, mode="eval"), skip_render_check=True)


def test_an_encoding_with_pedestrians_checks_too():
    env = td3dwa.NavEnv("room-10x15", train_config=str(ROOT / "launch" / "train" / "graph2.toml"))
    check_env(env, skip_render_check=True)


def test_seeds_choose_episodes():
    env = td3dwa.NavEnv("room-10x15")
    a, info = env.reset(seed=3)
    assert info["episode_number"] == 3
    b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    c, info = env.reset()
    assert info["episode_number"] == 4
    d, _ = td3dwa.NavEnv("room-10x15", episode=4).reset()
    np.testing.assert_array_equal(c, d)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.shape == env.observation_space.shape


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="mode"):
        td3dwa.NavEnv("room-10x15", mode="test")
    with pytest.raises(ValueError, match="no-such-room"):
        td3dwa.NavEnv("no-such-room")
    with pytest.raises(ValueError, match="planner \"astar\""):
        td3dwa.Planner("astar")
    env = td3dwa.NavVecEnv(2)
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2), np.float32))


def test_a_scenario_name_that_is_a_path_is_refused(tmp_path):
    """A scenario's name goes into the recordings' file names: a name that
    is a path is refused before anything is written."""
    f = tmp_path / "evil.toml"
    f.write_text('name = "../../escaped"\n')
    out = tmp_path / "a" / "b"
    with pytest.raises(ValueError, match="evil.toml.*`name`.*file names"):
        td3dwa.bench(scenarios=[str(f)], planners=["dwa"], episodes=1, record=str(out))
    with pytest.raises(ValueError, match="evil.toml.*`name`.*file names"):
        td3dwa.NavEnv(str(f))
    assert not list(tmp_path.rglob("*.mcap"))


def drive(env, planner, seed):
    """An evaluation episode of `planner` in `env`: the pose, command and
    reward of every step, and the outcome."""
    env.reset(seed=seed)
    planner.reset(env.native)
    steps, outcome = [], None
    while True:
        obs = env.observation()
        v, w = planner.act(obs)
        _, reward, terminated, truncated, info = env.step_command(v, w)
        steps.append((obs.pose, (v, w), reward))
        if terminated or truncated:
            return steps, env.observation().pose, info["outcome"]


@pytest.mark.parametrize("planner", ["dwa", "td3-dwa"])
def test_a_python_episode_is_the_rust_one_step_for_step(tmp_path, planner):
    seed = 7
    rows = td3dwa.bench(
        scenarios=["room-10x15"], planners=[planner], episodes=1, seed_start=seed, record=str(tmp_path)
    )
    assert len(rows) == 1
    info, rec_steps, result = read_recording(tmp_path / f"room-10x15-seed{seed}-{planner}.mcap")
    assert (info["seed"], info["planner"]) == (seed, planner)

    env = td3dwa.NavEnv("room-10x15", mode="eval")
    steps, last_pose, outcome = drive(env, td3dwa.Planner(planner, "room-10x15"), seed)
    # The recording holds every step and the final state.
    assert len(steps) == len(rec_steps) - 1 == result["steps"]
    assert outcome == result["outcome"]
    for k, ((pose, cmd, reward), rec) in enumerate(zip(steps, rec_steps)):
        want = rec["pose"]
        assert abs(pose[0] - want["x"]) <= MM and abs(pose[1] - want["y"]) <= MM, k
        assert abs(cmd[0] - rec["cmd"]["v"]) <= MM and abs(cmd[1] - rec["cmd"]["w"]) <= MM, k
        assert abs(reward - rec["reward"]) <= MM, k
    end = rec_steps[-1]["pose"]
    assert abs(last_pose[0] - end["x"]) <= MM and abs(last_pose[1] - end["y"]) <= MM
    # And the benchmark's figures are the episode's.
    key = {"goal": "successes", "collision": "collisions", "timeout": "timeouts"}[outcome]
    assert rows[0][key] == 1


def test_the_benchmark_from_python_does_not_depend_on_its_jobs():
    """`bench(jobs=...)`: the same figures on one thread as on three, but
    the planning times (measured beside the other episodes)."""
    def rows(jobs):
        out = td3dwa.bench(scenarios=["room-10x15"], planners=["dwa", "gap"], episodes=3, jobs=jobs)
        for r in out:
            assert r.pop("plan_jobs") == jobs
            del r["plan_ms_mean"], r["plan_ms_p99"]
        return out

    one = rows(1)
    assert len(one) == 2 and one[0]["episodes"] == 3
    assert rows(3) == one


def test_training_episodes_are_launch_trains(tmp_path, launch_bin):
    """`reset(seed=e)` in train mode is `launch train`'s episode e: the
    same start, goal, scan and (stepping with its commands) the same
    rewards and poses."""
    out = subprocess.run(
        [str(launch_bin), "train", "--episodes", "2", "--record-every", "1", "--run", "gym",
         "--runs", str(tmp_path)],
        capture_output=True, text=True,
    )
    assert out.returncode == 0, out.stderr
    recs = sorted((tmp_path / "gym" / "recordings").glob("*.mcap"))
    assert len(recs) == 2, recs
    env = td3dwa.NavEnv("room-10x15")
    for episode, path in enumerate(recs):
        info, steps, _ = read_recording(path)
        assert info["seed"] == episode
        env.reset(seed=episode)
        obs = env.observation()
        assert abs(obs.pose[0] - info["start"]["x"]) <= MM and abs(obs.pose[1] - info["start"]["y"]) <= MM
        assert abs(obs.goal[0] - info["goal"]["x"]) <= MM and abs(obs.goal[1] - info["goal"]["y"]) <= MM
        np.testing.assert_allclose(obs.ranges, steps[0]["ranges"], atol=MM)
        # The commands are stored to 1e-3, so the poses drift by at most
        # 0.05 mm a step: 30 steps stay within 2 mm.
        for k, s in enumerate(steps[:30]):
            if s["cmd"] is None:
                break
            pose = env.observation().pose
            assert abs(pose[0] - s["pose"]["x"]) < 2e-3 and abs(pose[1] - s["pose"]["y"]) < 2e-3, k
            _, reward, terminated, truncated, _ = env.step_command(s["cmd"]["v"], s["cmd"]["w"])
            assert abs(reward - s["reward"]) < 0.02, k
            if terminated or truncated:
                break


def test_the_vector_env_steps_its_own_episodes():
    n = 4
    venv = td3dwa.NavVecEnv(n, first=20)
    obs, _ = venv.reset()
    assert obs.shape == (n, venv.single_observation_space.shape[0])
    for i in range(n):
        single, _ = td3dwa.NavEnv("room-10x15").reset(seed=20 + i)
        np.testing.assert_array_equal(obs[i], single)
    # Against one environment stepped alone with the same actions.
    env = td3dwa.NavEnv("room-10x15")
    env.reset(seed=21)
    rng = np.random.default_rng(0)
    ended = False
    for _ in range(400):
        actions = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
        obs, rewards, terminated, truncated, infos = venv.step(actions)
        o, r, te, tr, _ = env.step(actions[1])
        assert rewards[1] == np.float32(r) and terminated[1] == te and truncated[1] == tr
        if te or tr:
            np.testing.assert_array_equal(infos["final_obs"][1], o)
            assert infos["_final_obs"][1]
            ended = True
            break
        np.testing.assert_array_equal(obs[1], o)
    assert ended, "an episode of 400 random steps ended"
    assert venv.observation_space.contains(obs)


def test_planners_act_within_the_limits():
    env = td3dwa.NavEnv("room-10x15", mode="eval")
    for name in ["dwa", "teb", "td3-dwa", "dqn-dwa", "search"]:
        p = td3dwa.Planner(name)
        assert p.name == name
        env.reset(seed=1)
        p.reset(env.native)
        v, w = p.act(env.observation())
        assert np.isfinite(v) and np.isfinite(w)


def test_a_random_policy_runs_an_episode():
    env = gym.wrappers.TimeLimit(td3dwa.NavEnv("room-10x15"), max_episode_steps=10_000)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(10_000):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            assert info["outcome"] in ("goal", "collision", "timeout")
            return
    pytest.fail("no end within the step limit")


def test_an_oversize_vector_env_is_a_value_error():
    """A vector env of a billion worlds raises instead of exhausting memory
    and aborting the interpreter."""
    for n in [0, 10**9]:
        with pytest.raises(ValueError, match="n: .* expected 1 to 1024"):
            td3dwa.NavVecEnv(n)
    with pytest.raises(ValueError, match="expected 1 to 1024"):
        td3dwa.rust_steps_per_s(10**9, 1)


def test_ctrl_c_stops_a_running_benchmark():
    """`bench()` runs with the interpreter released and takes Ctrl-C: a
    benchmark of hours stops within seconds of SIGINT with
    KeyboardInterrupt."""
    import signal
    import sys
    import time

    # Python takes Ctrl-C only where its parent left SIGINT at its
    # default: a shell's background job (`cmd &`) inherits it ignored, and
    # then no SIGINT reaches the interpreter at all. The child sets the
    # default handler, as an interactive session has it.
    script = (
        "import signal, sys, td3dwa\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "print('running', flush=True)\n"
        "try:\n"
        "    td3dwa.bench(scenarios=['room-25x25-actors'], planners=['teb'], episodes=100000, jobs=1)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', flush=True)\n"
        "    sys.exit(3)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "running"
        # Inside bench() by the time it has compiled its planners; a signal
        # before that raises KeyboardInterrupt all the same.
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 3, out
    assert "interrupted" in out
