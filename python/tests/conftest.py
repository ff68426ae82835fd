"""Shared helpers: reading the project's recordings with the `mcap`
package (an independent MCAP reader)."""

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[2]


def read_recording(path):
    """The project's JSON topics of a recording: info, steps, result."""
    info, steps, result = None, [], None
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=["/episode", "/step", "/result"]):
            data = json.loads(message.data)
            if channel.topic == "/episode":
                info = data
            elif channel.topic == "/step":
                steps.append(data)
            else:
                result = data
    return info, steps, result


@pytest.fixture(scope="session")
def launch_bin():
    """The `launch` binary the Rust tests built (`cargo build --release`
    builds it where they did not)."""
    exe = ROOT / "target" / "release" / "launch"
    if not exe.exists():
        cargo = shutil.which("cargo")
        assert cargo, "no target/release/launch and no cargo to build it"
        subprocess.run([cargo, "build", "--release", "-p", "launch"], cwd=ROOT, check=True)
    return exe


def pytest_sessionfinish(session, exitstatus):
    """Say on stderr what was not tested for want of an optional extra,
    as the Rust run does for the browser tests."""
    if os.environ.get("TD3DWA_SKIP_SB3"):
        print("\ntd3dwa: the Stable-Baselines3 tests were skipped (TD3DWA_SKIP_SB3 is set)", file=sys.__stderr__)
    elif importlib.util.find_spec("stable_baselines3") is None:
        print('\ntd3dwa: the Stable-Baselines3 tests were skipped (pip install "./python[sb3]" runs them)',
              file=sys.__stderr__)
