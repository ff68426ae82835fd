"""NavEnv.render(): the frame `launch render` draws, for the current step."""

import math
import os

import gymnasium as gym
import numpy as np
import pytest

import td3dwa

ROBOT = (30, 90, 200)  # sim_proc::render's robot colour
MARGIN = 0.3  # metres of white round the room


def robot_pixel(frame, env, px_per_m=40.0):
    """The colour of the frame a little behind the robot's centre (its
    heading tick runs forward from the centre)."""
    x, y, theta = env.observation().pose
    height_m = frame.shape[0] / px_per_m - 2 * MARGIN
    bx, by = x - 0.1 * math.cos(theta), y - 0.1 * math.sin(theta)
    col = int((bx + MARGIN) * px_per_m)
    row = int((height_m + MARGIN - by) * px_per_m)
    return tuple(int(c) for c in frame[row, col])


def test_frames_follow_the_robot_through_an_episode():
    env = td3dwa.NavEnv("room-10x15", mode="eval", render_mode="rgb_array")
    env.reset(seed=4)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    # The room of 10 x 15 m at 40 px/m, with its margin, in either orientation.
    assert sorted(first.shape[:2]) == sorted(round((s + 2 * MARGIN) * 40) for s in (10, 15))
    assert robot_pixel(first, env) == ROBOT
    planner = td3dwa.Planner("dwa", "room-10x15")
    planner.reset(env.native)
    frames, poses = [first], [env.observation().pose]
    for _ in range(30):
        v, w = planner.act(env.observation())
        _, _, terminated, truncated, _ = env.step_command(v, w)
        frames.append(env.render())
        poses.append(env.observation().pose)
        assert robot_pixel(frames[-1], env) == ROBOT
        if terminated or truncated:
            break
    moved = math.dist(poses[0][:2], poses[-1][:2])
    assert moved > 0.5, moved
    # Each frame is the state after its step: frames change as the robot moves.
    assert all(a.shape == b.shape for a, b in zip(frames, frames[1:]))
    assert sum(not np.array_equal(a, b) for a, b in zip(frames, frames[1:])) == len(frames) - 1
    # A reset starts the trails afresh: the first frame comes back.
    env.reset(seed=4)
    np.testing.assert_array_equal(env.render(), first)


def test_render_through_gymnasium_make_and_its_frame_rate():
    env = gym.make("td3dwa/Room25x25-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape[2] == 3 and frame.shape[0] == frame.shape[1]
    assert env.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.native.dt)


def test_without_a_render_mode_there_is_no_frame_and_human_is_refused():
    env = td3dwa.NavEnv("room-10x15")
    env.reset(seed=0)
    assert env.render() is None
    with pytest.raises(RuntimeError, match="keep_frames"):
        env.native.frame()
    with pytest.raises(ValueError, match="render_mode 'human'.*rgb_array"):
        td3dwa.NavEnv("room-10x15", render_mode="human")
    env = td3dwa.NavEnv("room-10x15", render_mode="rgb_array", px_per_m=-1.0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="px_per_m"):
        env.render()


def test_gymnasiums_check_passes_with_rendering():
    from gymnasium.utils.env_checker import check_env

    check_env(td3dwa.NavEnv("room-10x15", render_mode="rgb_array"))


def test_record_video_writes_every_frame_of_an_episode(tmp_path):
    """gymnasium.wrappers.RecordVideo (moviepy, from the test extras) turns
    the frames into an MP4, read back here frame by frame with ffmpeg."""
    try:
        import imageio_ffmpeg
        import moviepy  # noqa: F401
    except ImportError as e:
        why = f"RecordVideo needs moviepy (pip install \"./python[test]\"): {e}"
        if os.environ.get("TD3DWA_REQUIRE_ALL"):
            pytest.fail(why)
        pytest.skip(why)
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gym.make("td3dwa/Room10x15-v0", mode="eval", render_mode="rgb_array"),
        video_folder=str(tmp_path),
        episode_trigger=lambda _: True,
        disable_logger=True,
    )
    env.reset(seed=4)
    size = env.render().shape
    steps = 0
    while True:
        _, _, terminated, truncated, _ = env.step(np.array([0.5, 0.0], np.float32))
        steps += 1
        if terminated or truncated:
            break
    env.close()
    videos = sorted(tmp_path.glob("*.mp4"))
    assert len(videos) == 1, videos
    reader = imageio_ffmpeg.read_frames(str(videos[0]))
    meta = next(reader)
    assert tuple(meta["size"]) == (size[1], size[0])
    assert meta["fps"] == pytest.approx(env.metadata["render_fps"], rel=0.01)
    assert sum(1 for _ in reader) == steps + 1


def test_human_through_make_is_gymnasiums_window_over_our_frames():
    """gymnasium.make turns render_mode="human" into its HumanRendering
    wrapper over the rgb_array frames (a pygame window where pygame is
    installed); the vector env draws nothing and says so."""
    from gymnasium.wrappers import HumanRendering

    env = gym.make("td3dwa/Room10x15-v0", render_mode="human")
    wrappers = []
    while isinstance(env, gym.Wrapper):
        wrappers.append(type(env))
        env = env.env
    assert HumanRendering in wrappers and env.render_mode == "rgb_array"
    with pytest.raises(ValueError, match="NavVecEnv draws no frames"):
        gym.make_vec("td3dwa/Room10x15-v0", num_envs=2, render_mode="rgb_array")
