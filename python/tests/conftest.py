"""Shared helpers: reading the project's recordings with the `mcap`
package (an independent MCAP reader); Foxglove's published JSON schemas
(npm's `@foxglove/schemas`) and decoded protobuf messages in the JSON form
they describe."""

import base64
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from google.protobuf.message import Message
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[2]
JS = ROOT / "python" / "tests" / "js"
PACKAGE = JS / "node_modules" / "@foxglove" / "schemas" / "jsonschema"
# What the Foxglove tests need from npm (.ci/run installs it).
NPM_INSTALL = "npm install --prefix python/tests/js @foxglove/schemas@2.1.0 @foxglove/ws-protocol@0.8.0 ws@8.23.4"


def needs(why):
    """Skips the test for want of `why`, or fails it where every test must
    run (TD3DWA_REQUIRE_ALL)."""
    if os.environ.get("TD3DWA_REQUIRE_ALL"):
        pytest.fail(why)
    pytest.skip(why)


def published_schemas():
    node = shutil.which("node")
    if node is None or not PACKAGE.with_suffix(".js").exists():
        needs(f"needs node and `{NPM_INSTALL}`")
    out = subprocess.run(
        [node, "-e", "process.stdout.write(JSON.stringify(require(process.argv[1])))", str(PACKAGE)],
        capture_output=True, text=True, check=True,
    )
    return json.loads(out.stdout)


def strict(schema):
    """The schema with every property it names required and no others
    allowed: what we write must be exactly Foxglove's message."""
    if isinstance(schema, dict):
        schema = {k: strict(v) for k, v in schema.items()}
        if schema.get("type") == "object" and "properties" in schema:
            schema["required"] = sorted(schema["properties"])
            schema["additionalProperties"] = False
    elif isinstance(schema, list):
        schema = [strict(v) for v in schema]
    return schema


def to_json(msg: Message):
    """A decoded protobuf message in the JSON form Foxglove's JSON schemas
    describe: times as {sec, nsec}, enums as integers, bytes as base64,
    every field present."""
    name = msg.DESCRIPTOR.full_name
    if name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        return {"sec": msg.seconds, "nsec": msg.nanos}
    out = {}
    for f in msg.DESCRIPTOR.fields:
        v = getattr(msg, f.name)
        if f.message_type is not None:
            if f.is_repeated:
                out[f.name] = [to_json(x) for x in v]
            else:
                out[f.name] = to_json(v)
        elif f.type == f.TYPE_BYTES:
            out[f.name] = base64.b64encode(v).decode()
        elif f.is_repeated:
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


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
