"""Stable-Baselines3's TD3 against ``launch train``, in one run.

    python -m td3dwa.compare_sb3 --seconds 120

Both train TD3 on the same scenario's training episodes (``NavEnv``'s
episode ``e`` is ``launch train``'s), with the same networks (two hidden
layers of ``[td3] hidden``), batch, learning rates, discount, target
smoothing, policy delay, warm-up, replay capacity, n-step returns and
Gaussian exploration noise: every one read from ``launch train``'s own
settings (``_native.train_settings``), so the two cannot drift apart.
What stays different is each library's own exploration and replay:
``launch train`` takes the paper's epsilon-greedy random actions
(epsilon 1.0, times 0.992 per episode, so still mostly random when its
warm-up ends) and prioritized replay; Stable-Baselines3 acts uniformly at
random for its warm-up steps, then by its policy with the noise, and
samples its buffer uniformly. ``--config FILE`` takes a ``launch train``
settings file for both (its ``[encoding]`` and ``[path]`` reach
``NavEnv``; a file with a ``[[scenario]]`` mixture, a ``[reward]``, DQN
or ``execute = "fusion"`` is refused: ``NavEnv`` would not run it).

Each trains for the same wall-clock budget, one after the other (not side
by side: they would share the cores). ``launch train`` checks the budget
at each episode's start, so it may go on for the rest of one episode
(at most 300 steps); its time also counts its process's start and its
last save. Each row gives the seconds it took, and its rates are over
them. Then both policies drive the same
held-out evaluation seeds (default 8000..8040, the range ``launch train
--eval-every`` scores on, which no reported table uses), raw (the network's
action on the dynamic window, no DWA), through the same ``NavEnv.step``.

Printed: env steps, updates (gradient steps of the critics), both per
second of training; held-out goals and collisions with Wilson 95%
intervals, and the seeds where exactly one of the two reached the goal
with the exact two-sided sign test's p on them (paired on the seeds).
``--json FILE`` writes the same figures; ``--report FILE.md#NAME``
puts the printed table in a Markdown file, between the lines
``<!-- compare-sb3:NAME -->`` and ``<!-- /compare-sb3:NAME -->``, with
the command that produced it (the README's table is written so).

Needs the ``sb3`` extra (``pip install "./python[sb3]"``) and the
``launch`` binary (``cargo build --release -p launch``; found on PATH, at
``target/release/launch`` under the working folder, or ``--launch``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import NavEnv, Policy, _native


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def sign_test(a: int, b: int) -> float:
    """The exact two-sided sign test's p for a against b discordant pairs."""
    n = a + b
    if n == 0:
        return 1.0
    k = min(a, b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


def find_launch(given: str | None) -> Path:
    """The ``launch`` binary: ``--launch``, else PATH, else
    ``target/release/launch`` under the working folder."""
    if given:
        p = Path(given)
        if not p.is_file():
            raise SystemExit(f"--launch {given}: no such file")
        return p
    found = shutil.which("launch")
    if found:
        return Path(found)
    local = Path.cwd() / "target" / "release" / "launch"
    if local.is_file():
        return local
    raise SystemExit(
        "no launch binary: build it with `cargo build --release -p launch` in the project, "
        "or pass --launch PATH"
    )


def sb3_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """Stable-Baselines3 TD3's keywords for ``launch train``'s settings."""
    td3 = cfg["td3"]
    if td3["actor_lr"] != td3["critic_lr"]:
        raise SystemExit(
            f"launch train's actor and critic learning rates differ ({td3['actor_lr']}, "
            f"{td3['critic_lr']}); Stable-Baselines3's TD3 takes one"
        )
    return {
        "learning_rate": td3["actor_lr"],
        "buffer_size": cfg["capacity"],
        "learning_starts": cfg["warmup"],
        "batch_size": cfg["batch"],
        "tau": td3["tau"],
        "gamma": td3["gamma"],
        "train_freq": cfg["update_every"],
        "gradient_steps": 1,
        "n_steps": cfg["n_step"],
        "policy_delay": td3["policy_delay"],
        "target_policy_noise": td3["policy_noise"],
        "target_noise_clip": td3["noise_clip"],
        "policy_kwargs": {"net_arch": [td3["hidden"], td3["hidden"]]},
    }


def held_out(act, scenario: str, config: str | None, seeds: range) -> list[str]:
    """Each seed's outcome with ``act(obs) -> action`` driving."""
    env = NavEnv(scenario, mode="eval", train_config=config)
    outcomes = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            if terminated or truncated:
                outcomes.append(info["outcome"])
                break
    return outcomes


def train_sb3(scenario: str, seconds: float, cfg: dict[str, Any], config: str | None, threads: int):
    """SB3 TD3 on ``NavEnv`` for ``seconds`` of wall clock."""
    try:
        import torch
        from stable_baselines3 import TD3
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.logger import Logger
        from stable_baselines3.common.noise import NormalActionNoise
    except ImportError as e:
        raise SystemExit(f"{e}: install the sb3 extra, pip install \"./python[sb3]\"") from e

    torch.set_num_threads(threads)

    class Budget(BaseCallback):
        """Stops at the first step past the budget; counts episodes."""

        def _on_training_start(self) -> None:
            self.t0 = time.perf_counter()
            self.episodes = 0

        def _on_step(self) -> bool:
            self.episodes += int(np.sum(self.locals["dones"]))
            return time.perf_counter() - self.t0 < seconds

    env = NavEnv(scenario, mode="train", train_config=config)
    noise = NormalActionNoise(np.zeros(2), np.full(2, cfg["action_noise"]))
    # seed=0: SB3's first reset is reset(seed=0), training episode 0, where
    # launch train starts too; the next ones follow in order.
    model = TD3("MlpPolicy", env, action_noise=noise, seed=0, device="cpu", **sb3_settings(cfg))
    t0 = time.perf_counter()
    # A logger with no outputs: SB3's default makes a folder in /tmp.
    model.set_logger(Logger(folder=None, output_formats=[]))
    budget = Budget()
    model.learn(total_timesteps=10**12, callback=budget, log_interval=None)
    wall = time.perf_counter() - t0
    return model, {"env_steps": int(model.num_timesteps), "updates": int(model._n_updates),
                   "episodes": budget.episodes, "seconds": wall}


def train_ours(launch: Path, scenario: str, seconds: float, config: str | None, runs: Path):
    """``launch train`` for ``seconds`` of wall clock, in one process."""
    cmd = [str(launch), "train", "--scenario", scenario, "--seconds", str(seconds),
           "--episodes", str(10**9), "--run", "compare", "--runs", str(runs)]
    if config:
        cmd += ["--config", config]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    run = runs / "compare"
    with open(run / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    steps = sum(int(r["steps"]) for r in rows)
    updates = sum(int(r["updates"]) for r in rows)
    return run, {"env_steps": steps, "updates": updates, "episodes": len(rows), "seconds": wall}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m td3dwa.compare_sb3", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="room-10x15", help="a preset or a scenario file (default room-10x15)")
    ap.add_argument("--seconds", type=float, default=120.0, help="wall-clock training budget of each (default 120)")
    ap.add_argument("--eval-start", type=int, default=8000, help="first held-out evaluation seed (default 8000)")
    ap.add_argument("--eval-episodes", type=int, default=40, help="held-out episodes (default 40)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch's threads (default 1: launch train's learner runs on one)")
    ap.add_argument("--config", help="a launch train settings file for both (default: launch train's own)")
    ap.add_argument("--launch", help="the launch binary (default: PATH, then ./target/release/launch)")
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--report", metavar="FILE.md#NAME",
                    help="put the table in FILE.md between <!-- compare-sb3:NAME --> and <!-- /compare-sb3:NAME -->")
    args = ap.parse_args(argv)
    report = None
    if args.report:
        path, _, name = args.report.partition("#")
        if not name:
            ap.error(f"--report {args.report}: expected FILE.md#NAME")
        report = (Path(path), name)
        if not report[0].is_file():
            ap.error(f"--report {args.report}: no such file {path}")
        markers(report[0].read_text(), name, args.report)
    if args.json and not Path(args.json).resolve().parent.is_dir():
        ap.error(f"--json {args.json}: no such folder {Path(args.json).resolve().parent}")
    if not (args.seconds > 0 and math.isfinite(args.seconds)):
        ap.error(f"--seconds {args.seconds}: not a positive number of seconds")
    if args.eval_start < 0:
        ap.error(f"--eval-start {args.eval_start}: seeds are 0 or more")
    if args.eval_episodes < 1:
        ap.error(f"--eval-episodes {args.eval_episodes}: at least 1")
    if args.threads < 1:
        ap.error(f"--threads {args.threads}: at least 1")
    try:
        cfg = json.loads(_native.train_settings(args.config))
        NavEnv(args.scenario, mode="eval", train_config=args.config)
    except ValueError as e:
        ap.error(str(e))
    for key, why in [("scenario", "a [[scenario]] mixture"), ("reward", "a [reward]")]:
        if key in cfg:
            ap.error(f"--config {args.config}: {why}, which NavEnv does not run; name the scenario with --scenario")
    if cfg["algorithm"] != "td3" or cfg["execute"] != "policy":
        ap.error(f"--config {args.config}: algorithm {cfg['algorithm']!r}, execute {cfg['execute']!r}; "
                 "the comparison is of TD3 executing its own actions (td3, policy)")
    launch = find_launch(args.launch)
    seeds = range(args.eval_start, args.eval_start + args.eval_episodes)

    print(f"training launch train for {args.seconds:g} s ...", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="td3dwa-compare-") as tmp:
        run, ours = train_ours(launch, args.scenario, args.seconds, args.config, Path(tmp))
        policy = Policy("td3", str(run))
        ours["outcomes"] = held_out(lambda o: policy.outputs(o[None, :])[0], args.scenario, args.config, seeds)
    print(f"training Stable-Baselines3 TD3 for {args.seconds:g} s ...", file=sys.stderr)
    model, sb3 = train_sb3(args.scenario, args.seconds, cfg, args.config, args.threads)
    sb3["outcomes"] = held_out(lambda o: model.predict(o, deterministic=True)[0], args.scenario, args.config, seeds)

    rows = {"launch train": ours, "stable-baselines3": sb3}
    for r in rows.values():
        n = len(r["outcomes"])
        r["goals"] = r["outcomes"].count("goal")
        r["collisions"] = r["outcomes"].count("collision")
        r["success_ci95"] = wilson(r["goals"], n)
        r["collision_ci95"] = wilson(r["collisions"], n)
        r["env_steps_per_s"] = r["env_steps"] / r["seconds"]
        r["updates_per_s"] = r["updates"] / r["seconds"]
    only_ours = sum(a == "goal" != b for a, b in zip(ours["outcomes"], sb3["outcomes"]))
    only_sb3 = sum(b == "goal" != a for a, b in zip(ours["outcomes"], sb3["outcomes"]))
    p = sign_test(only_ours, only_sb3)

    lines: list[str] = []

    def say(line: str) -> None:
        print(line)
        lines.append(line)

    say(f"{args.scenario}, a budget of {args.seconds:g} s of training each (torch threads {args.threads}), "
          f"held-out seeds {seeds.start}..{seeds.stop} (evaluation domain), raw policies")
    say(f"{'trainer':<18} {'seconds':>7} {'episodes':>8} {'env steps':>10} {'updates':>8} {'env steps/s':>11} "
          f"{'updates/s':>9}  {'goals':>5} {'(95% CI)':>13}  {'collisions':>10} {'(95% CI)':>13}")
    for name, r in rows.items():
        n = len(r["outcomes"])
        s, c = r["success_ci95"], r["collision_ci95"]
        say(f"{name:<18} {r['seconds']:>7.1f} {r['episodes']:>8} {r['env_steps']:>10} {r['updates']:>8} "
              f"{r['env_steps_per_s']:>11.0f} {r['updates_per_s']:>9.0f}  {r['goals']:>2}/{n:<2} "
              f"({s[0]:.2f}..{s[1]:.2f})  {r['collisions']:>7}/{n:<2} ({c[0]:.2f}..{c[1]:.2f})")
    ratio = ours["env_steps_per_s"] / max(sb3["env_steps_per_s"], 1e-9)
    say(f"env steps/s, launch train over stable-baselines3: {ratio:.2f}")
    say(f"goal on one only: launch train {only_ours}, stable-baselines3 {only_sb3}; "
          f"sign test p = {p:.3f}" + ("  (not significant)" if p >= 0.05 else ""))
    if args.json:
        out = {"scenario": args.scenario, "config": args.config, "seconds": args.seconds, "threads": args.threads,
               "eval_seeds": [seeds.start, seeds.stop], "trainers": rows,
               "goal_on_one_only": {"launch train": only_ours, "stable-baselines3": only_sb3},
               "sign_test_p": p}
        tmp = Path(args.json).with_name("." + Path(args.json).name + ".tmp")
        tmp.write_text(json.dumps(out, indent=1))
        os.replace(tmp, args.json)
    if report:
        command = "python -m td3dwa.compare_sb3 " + shell_words(argv if argv is not None else sys.argv[1:])
        write_report(report[0], report[1], command, lines)
    return 0


def shell_words(args: list[str]) -> str:
    """The arguments as a shell takes them, quoting only where one must
    (``FILE.md#NAME`` needs none: ``#`` opens a comment only at a word's
    start)."""
    return " ".join(a if re.fullmatch(r"[\w@%+=:,./-][\w@%+=:,./#-]*", a) else shlex.quote(a) for a in args)


def markers(text: str, name: str, flag: str) -> tuple[int, int]:
    """The line numbers of NAME's opening and closing markers in text."""
    rows = text.splitlines()
    opening, closing = f"<!-- compare-sb3:{name} -->", f"<!-- /compare-sb3:{name} -->"
    if opening not in rows or closing not in rows[rows.index(opening):]:
        raise SystemExit(f"--report {flag}: the file has no lines {opening} ... {closing}")
    start = rows.index(opening)
    return start, rows.index(closing, start)


def write_report(path: Path, name: str, command: str, lines: list[str]) -> None:
    """The table between NAME's markers in path, written atomically."""
    text = path.read_text()
    rows = text.splitlines()
    start, end = markers(text, name, f"{path}#{name}")
    block = [f"Produced by `{command}` ({os.cpu_count()} CPUs, {time.strftime('%Y-%m-%d')}):", "",
             "```", *lines, "```"]
    rows[start + 1:end] = block
    tmp = path.with_name("." + path.name + ".tmp")
    tmp.write_text("\n".join(rows) + ("\n" if text.endswith("\n") else ""))
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
