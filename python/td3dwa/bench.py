"""Env steps/s of the vectorised Python environment against the Rust
simulator alone, in one run: ``python -m td3dwa.bench [--envs 16]
[--steps 300] [--runs 5] [--scenario room-10x15]``.

Each run times, one after the other on the same machine: the simulator
from Rust with no encoding (``sim``), the same with the observations
encoded as the Python environment returns them (``rust-vec``), and
:class:`td3dwa.NavVecEnv` stepped from Python with numpy's random actions
(``python-vec``). Medians over the runs; ``python_of_sim`` is the median of
the runs' own ratios.
"""

import argparse
import statistics
import time

import numpy as np

import td3dwa


def python_steps_per_s(n, steps, scenario, seed):
    env = td3dwa.NavVecEnv(n, scenario)
    env.reset(seed=0)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(-1.0, 1.0, size=(n, 2)).astype(np.float32))
    return n * steps / (time.perf_counter() - t0)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m td3dwa.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=300, help="steps of every environment per run")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--scenario", default="room-10x15")
    a = p.parse_args(argv)
    rows = {"sim": [], "rust-vec": [], "python-vec": []}
    ratios = []
    for r in range(a.runs):
        sim = td3dwa.rust_steps_per_s(a.envs, a.steps, a.scenario, r, False)
        vec = td3dwa.rust_steps_per_s(a.envs, a.steps, a.scenario, r, True)
        py = python_steps_per_s(a.envs, a.steps, a.scenario, r)
        rows["sim"].append(sim)
        rows["rust-vec"].append(vec)
        rows["python-vec"].append(py)
        ratios.append(py / sim)
    print(f"{a.scenario}, {a.envs} environments, {a.steps} steps each, median of {a.runs} runs")
    print(f"{'path':<12} {'env steps/s':>12}  runs")
    for k, v in rows.items():
        print(f"{k:<12} {statistics.median(v):>12.0f}  " + " ".join(f"{x:.0f}" for x in v))
    print(f"python_of_sim {statistics.median(ratios):.2f}  (runs " + " ".join(f"{x:.2f}" for x in ratios) + ")")
    return statistics.median(ratios)


if __name__ == "__main__":
    main()
