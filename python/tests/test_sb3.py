"""Stable-Baselines3 as a client: its own environment checker, its TD3 on
``NavEnv`` unwrapped (SB3 adds its ``Monitor``, whose statistics go under
``info["episode"]``), the example script, and ``python -m
td3dwa.compare_sb3`` on a short budget.

Needs the ``sb3`` extra (``pip install "./python[sb3]"``, which `.ci/run`
installs); without it the tests are skipped (and the run says so on
stderr), unless TD3DWA_REQUIRE_ALL is set. TD3DWA_SKIP_SB3 skips them
whatever is installed (.ci/wheel, whose run before had them)."""

import io
import json
import os
import subprocess
import sys
import warnings
import zipfile

import pytest

import td3dwa
from conftest import ROOT

if os.environ.get("TD3DWA_SKIP_SB3"):
    # .ci/wheel: the run before had them.
    pytest.skip("TD3DWA_SKIP_SB3 is set", allow_module_level=True)
try:
    import stable_baselines3  # noqa: F401
except ImportError:
    if os.environ.get("TD3DWA_REQUIRE_ALL"):
        raise
    pytest.skip('needs the sb3 extra: pip install "./python[sb3]"', allow_module_level=True)

import torch
from stable_baselines3 import TD3
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.logger import HumanOutputFormat, Logger

# Networks this small run fastest on one thread, and a loaded machine's
# other cores are not this test's.
torch.set_num_threads(1)

from td3dwa import compare_sb3

TTC = str(ROOT / "launch" / "train" / "mixture-td3-ttc.toml")


@pytest.mark.parametrize(
    "scenario,mode,config",
    [("room-10x15", "train", None), ("room-25x25-actors", "eval", None),
     ("room-10x15-blind", "train", None), ("room-10x15-actors", "train", TTC)],
)
def test_sb3_check_env_passes_without_warnings(scenario, mode, config):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        check_env(td3dwa.NavEnv(scenario, mode=mode, train_config=config), warn=True)
    assert [str(w.message) for w in seen] == []


def test_sb3_td3_trains_on_the_env_unwrapped():
    env = td3dwa.NavEnv("room-10x15")
    model = TD3("MlpPolicy", env, learning_starts=200, batch_size=64, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32]})
    table = io.StringIO()
    model.set_logger(Logger(folder=None, output_formats=[HumanOutputFormat(table)]))
    # log_interval=1 dumps the logs at every episode's end: where an int
    # under info["episode"] once stopped it.
    model.learn(total_timesteps=1500, log_interval=1)
    # The dumps hold the Monitor's statistics.
    assert "ep_rew_mean" in table.getvalue() and "ep_len_mean" in table.getvalue()
    assert model.num_timesteps == 1500
    assert model._n_updates == 1500 - 200
    stats = list(model.ep_info_buffer)
    assert stats, "no episode ended in 1500 steps"
    assert all(set(s) >= {"r", "l", "t"} for s in stats)
    assert all(1 <= s["l"] <= 300 for s in stats)
    assert sum(s["l"] for s in stats) <= 1500
    # SB3's Monitor counted the episodes we numbered: the env is on the next.
    assert env.episode == len(stats)
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)


# SB3 warns, loading its own saved model, that n_steps goes to the buffer it saved.
@pytest.mark.filterwarnings("ignore:`n_steps=3` is ignored")
def test_the_example_script_trains_saves_and_scores(tmp_path):
    model_path = tmp_path / "model.zip"
    out = subprocess.run(
        [sys.executable, str(ROOT / "python" / "examples" / "sb3_td3.py"), "--steps", "2500",
         "--eval-episodes", "2", "--save", str(model_path),
         "--threads", "1"],
        capture_output=True, text=True, timeout=1200,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    last = out.stdout.strip().splitlines()[-1]
    assert last.startswith("held-out: goal "), out.stdout[-2000:]
    counts = [int(part.split("/")[0]) for part in last.split()[2::2]]
    assert sum(counts) == 2, last
    assert zipfile.is_zipfile(model_path)
    assert TD3.load(model_path, device="cpu").num_timesteps == 2500


def test_compare_sb3_trains_both_for_the_budget(tmp_path, launch_bin, capsys):
    out = tmp_path / "compare.json"
    page = tmp_path / "page.md"
    page.write_text("# A page\n\n<!-- compare-sb3:t -->\nold\n<!-- /compare-sb3:t -->\n\nafter\n")
    # A short warm-up, so that both update within the budget on a slow machine.
    config = tmp_path / "train.toml"
    config.write_text("warmup = 200\n")
    budget = 12.0
    argv = ["--seconds", str(budget), "--eval-episodes", "3", "--launch", str(launch_bin),
            "--config", str(config), "--json", str(out), "--report", f"{page}#t"]
    assert compare_sb3.main(argv) == 0
    printed = capsys.readouterr().out
    assert "launch train" in printed and "stable-baselines3" in printed
    # The page holds what was printed, with the command, between its markers.
    text = page.read_text()
    assert text.startswith("# A page\n\n<!-- compare-sb3:t -->\nProduced by `python -m td3dwa.compare_sb3 --seconds 12.0")
    assert text.endswith("```\n<!-- /compare-sb3:t -->\n\nafter\n") and "old" not in text
    assert printed.strip() in text
    figures = json.loads(out.read_text())
    settings = json.loads(td3dwa._native.train_settings(str(config)))
    assert settings["warmup"] == 200 and figures["config"] == str(config)
    for name, r in figures["trainers"].items():
        # Both learned: past the shared warm-up, one update per step after it.
        assert r["env_steps"] > settings["warmup"], name
        assert 0 < r["updates"] <= r["env_steps"] - settings["warmup"] + 1, name
        assert r["episodes"] > 0, name
        # The budget held (each stops at its first step or episode past it).
        assert r["seconds"] >= budget, name
        assert r["env_steps_per_s"] == pytest.approx(r["env_steps"] / r["seconds"])
        assert len(r["outcomes"]) == 3
        assert r["goals"] + r["collisions"] <= 3
        lo, hi = r["success_ci95"]
        assert 0 <= lo <= r["goals"] / 3 <= hi <= 1
    assert figures["eval_seeds"] == [8000, 8003]


def test_compare_sb3_takes_launch_trains_settings():
    cfg = json.loads(td3dwa._native.train_settings())
    kw = compare_sb3.sb3_settings(cfg)
    assert kw["batch_size"] == cfg["batch"] == 128
    assert kw["policy_kwargs"] == {"net_arch": [cfg["td3"]["hidden"]] * 2}
    assert kw["n_steps"] == cfg["n_step"]
    assert kw["learning_starts"] == cfg["warmup"]
    assert (kw["tau"], kw["gamma"], kw["policy_delay"]) == (
        cfg["td3"]["tau"], cfg["td3"]["gamma"], cfg["td3"]["policy_delay"])
    # A training file's settings, not only the defaults.
    mix = json.loads(td3dwa._native.train_settings(str(ROOT / "launch" / "train" / "mixture-td3.toml")))
    assert compare_sb3.sb3_settings(mix)["buffer_size"] == mix["capacity"]


@pytest.mark.parametrize(
    "args,says",
    [(["--seconds", "0"], "--seconds 0.0: not a positive number"),
     (["--eval-episodes", "0"], "--eval-episodes 0: at least 1"),
     (["--launch", "/nonexistent/launch"], "--launch /nonexistent/launch: no such file"),
     (["--report", "README.md"], "--report README.md: expected FILE.md#NAME"),
     (["--report", "README.md#nowhere"], "the file has no lines <!-- compare-sb3:nowhere -->"),
     (["--report", "nowhere.md#x"], "--report nowhere.md#x: no such file nowhere.md"),
     (["--json", "/nonexistent/dir/out.json"], "--json /nonexistent/dir/out.json: no such folder /nonexistent/dir"),
     (["--eval-start", "-1"], "--eval-start -1: seeds are 0 or more"),
     (["--scenario", "room-1x1"], "room-1x1"),
     (["--config", "launch/train/mixture-td3.toml"], "a [[scenario]] mixture, which NavEnv does not run"),
     (["--config", "launch/train/dqn.toml"], "algorithm 'dqn'")],
)
def test_compare_sb3_refuses_bad_flags_by_name(args, says):
    out = subprocess.run([sys.executable, "-m", "td3dwa.compare_sb3", *args],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode != 0
    assert says in out.stderr


def test_the_reported_command_quotes_only_what_a_shell_needs():
    assert compare_sb3.shell_words(["--report", "README.md#readme", "--seconds", "120"]) == \
        "--report README.md#readme --seconds 120"
    assert compare_sb3.shell_words(["--scenario", "a b.toml", "#x"]) == "--scenario 'a b.toml' '#x'"


def test_wilson_and_sign_test():
    lo, hi = compare_sb3.wilson(0, 40)
    assert lo == 0 and hi == pytest.approx(0.0876, abs=1e-3)
    lo, hi = compare_sb3.wilson(20, 40)
    assert lo == pytest.approx(0.352, abs=1e-3) and hi == pytest.approx(0.648, abs=1e-3)
    assert compare_sb3.sign_test(0, 0) == 1.0
    assert compare_sb3.sign_test(5, 6) == 1.0
    assert compare_sb3.sign_test(10, 0) == pytest.approx(2 / 1024)
