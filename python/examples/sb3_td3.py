"""Stable-Baselines3's TD3 on a td3-dwa room, as any Gymnasium environment.

    pip install "./python[sb3]"
    python python/examples/sb3_td3.py --steps 50000 --save sb3-td3.zip

Trains on the room's training episodes (``gymnasium.make`` with the
registered id; Stable-Baselines3 wraps it in its ``Monitor`` itself), then
scores the policy on held-out evaluation seeds, the range ``launch train
--eval-every`` uses. For a like-for-like run against ``launch train`` on
the same settings and wall-clock budget: ``python -m td3dwa.compare_sb3``.
"""

import argparse
import sys

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.noise import NormalActionNoise

import td3dwa  # registers the td3dwa/ ids


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="td3dwa/Room10x15-v0", help=f"one of {', '.join(td3dwa.ENV_IDS)}")
    ap.add_argument("--steps", type=int, default=50_000, help="env steps to train")
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--save", help="where to save the model (.zip)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch's threads (default 1: networks this small run fastest on one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    env = gym.make(args.env)  # mode="train": the training seeds
    model = TD3(
        "MlpPolicy",
        env,
        learning_starts=min(2000, args.steps // 2),
        batch_size=128,
        n_steps=3,
        action_noise=NormalActionNoise(np.zeros(2), np.full(2, 0.1)),
        policy_kwargs={"net_arch": [128, 128]},
        device="cpu",
        seed=0,
        verbose=1,
    )
    # Its table on stdout only (SB3's default logger also makes a folder in /tmp).
    model.set_logger(Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)]))
    model.learn(total_timesteps=args.steps, log_interval=10)
    if args.save:
        model.save(args.save)

    # Held-out evaluation seeds 8000.. (never trained on).
    test = gym.make(args.env, mode="eval")
    outcomes = []
    for seed in range(8000, 8000 + args.eval_episodes):
        obs, _ = test.reset(seed=seed)
        while True:
            obs, _, terminated, truncated, info = test.step(model.predict(obs, deterministic=True)[0])
            if terminated or truncated:
                outcomes.append(info["outcome"])
                break
    n = len(outcomes)
    print(f"held-out: goal {outcomes.count('goal')}/{n}  collision {outcomes.count('collision')}/{n}  "
          f"timeout {outcomes.count('timeout')}/{n}")


if __name__ == "__main__":
    main()
