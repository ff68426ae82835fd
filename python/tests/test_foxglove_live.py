"""`launch view --live` seen by a third-party client: npm's
`@foxglove/ws-protocol` FoxgloveClient (js/live_client.mjs) subscribes to
what the server advertises; each /tf, /scan and /scene message is decoded
from the schema the server advertised (a protobuf FileDescriptorSet) and
checked against Foxglove's published JSON schemas, as test_foxglove.py
checks the recordings. The served poses are the recording's, in order,
and a recording written while the client is connected is played next.

The npm packages are installed by `.ci/run` (conftest.NPM_INSTALL);
elsewhere the test is skipped with the command to run, unless
TD3DWA_REQUIRE_ALL is set."""

import base64
import json
import math
import queue
import re
import shutil
import signal
import subprocess
import threading
import time

import jsonschema
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from conftest import JS, NPM_INSTALL, needs, published_schemas, read_recording, strict, to_json

CLIENT = JS / "live_client.mjs"
CHECKED = {"/tf": "FrameTransform", "/scan": "LaserScan", "/scene": "SceneUpdate"}
# Messages of each checked topic the client waits for, in each of the two
# episodes.
COUNT = 20
# A generous bound on anything the test waits for, in seconds.
DEADLINE = 120


def message_class(schema_name, schema_b64):
    """The protobuf class of `schema_name` from a FileDescriptorSet sent as
    base64 (as the protocol sends a binary schema)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64)).file
    by_name = {f.name: f for f in files}
    pool = descriptor_pool.DescriptorPool()
    added = set()

    def add(name):
        if name in added:
            return
        for dep in by_name[name].dependency:
            add(dep)
        pool.Add(by_name[name])
        added.add(name)

    for f in files:
        add(f.name)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class Lines:
    """A process's stdout lines, read on a thread so that a wait for one
    has a deadline."""

    def __init__(self, proc):
        self.queue = queue.Queue()
        self.seen = []
        threading.Thread(target=self._read, args=(proc.stdout,), daemon=True).start()

    def _read(self, stream):
        for line in stream:
            self.queue.put(line)
        self.queue.put(None)

    def wait_for(self, pattern, timeout=DEADLINE):
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            assert left > 0, f"no line matching {pattern!r} in {timeout} s; got {self.seen}"
            try:
                line = self.queue.get(timeout=left)
            except queue.Empty:
                continue
            assert line is not None, f"the process ended before a line matching {pattern!r}; got {self.seen}"
            self.seen.append(line)
            m = re.search(pattern, line)
            if m:
                return m


def yaw(q):
    """The rotation about z of a quaternion that has no other."""
    return 2 * math.atan2(q.z, q.w)


def test_a_live_episode_follows_foxglove_s_published_schemas(tmp_path, launch_bin):
    node = shutil.which("node")
    if node is None or not (JS / "node_modules" / "@foxglove" / "ws-protocol").exists() \
            or not (JS / "node_modules" / "ws").exists():
        needs(f"needs node and `{NPM_INSTALL}`")
    schemas = published_schemas()
    validators = {t: jsonschema.Draft7Validator(strict(schemas[n])) for t, n in CHECKED.items()}

    # Two recordings of seed 0: the DWA's and the clairvoyant bound's.
    made, live = tmp_path / "made", tmp_path / "live"
    live.mkdir()
    subprocess.run(
        [str(launch_bin), "bench", "--episodes", "1", "--planners", "dwa", "--scenario", "room-10x15-actors",
         "--record", str(made)],
        cwd=tmp_path, check=True, capture_output=True, timeout=600,
    )
    first, second = made / "room-10x15-actors-seed0-dwa.mcap", made / "room-10x15-actors-seed0-clairvoyant.mcap"
    shutil.copy(first, live / first.name)
    steps = {}
    for path in (first, second):
        info, s, _ = read_recording(path)
        steps[info["planner"]] = s
    assert set(steps) == {"dwa", "clairvoyant"}

    errors = open(tmp_path / "server.err", "w+")
    server = subprocess.Popen(
        [str(launch_bin), "view", "--live", str(live), "--port", "0", "--speed", "4"],
        stdout=subprocess.PIPE, stderr=errors, text=True,
    )
    try:
        out = Lines(server)
        url = out.wait_for(r"serving (ws://127\.0\.0\.1:\d+)").group(1)
        out.wait_for(r"playing .*seed0-dwa\.mcap")
        client = subprocess.Popen(
            [node, str(CLIENT), url, str(COUNT), "2", str(DEADLINE)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=JS,
        )
        received = []
        copied = False
        for line in client.stdout:
            m = json.loads(line)
            received.append(m)
            if m["topic"] == "/episode" and not copied:
                # Written while the client is connected: played next.
                shutil.copy(second, live / second.name)
                copied = True
        client.wait(timeout=DEADLINE)
        assert client.returncode == 0, client.stderr.read()
        out.wait_for(r"playing .*seed0-clairvoyant\.mcap")
    finally:
        # Ctrl-C stops it.
        server.send_signal(signal.SIGINT)
        server.wait(timeout=DEADLINE)
    errors.seek(0)
    assert server.returncode == 0, errors.read()

    # Every checked message follows the published schema, from the schema
    # the server advertised.
    classes = {}
    seen = dict.fromkeys(CHECKED, 0)
    for m in received:
        if m["topic"] not in CHECKED:
            assert m["encoding"] == "json" and m["schemaEncoding"] == "jsonschema"
            continue
        assert m["schemaName"] == "foxglove." + CHECKED[m["topic"]]
        assert m["schemaEncoding"] == m["encoding"] == "protobuf"
        key = (m["schemaName"], m["schema"])
        if key not in classes:
            classes[key] = message_class(*key)
        decoded = classes[key].FromString(base64.b64decode(m["data"]))
        errors = list(validators[m["topic"]].iter_errors(to_json(decoded)))
        assert not errors, f"{m['topic']}: {errors[0].message} at {list(errors[0].path)}"
        m["decoded"] = decoded
        seen[m["topic"]] += 1
    assert all(n >= COUNT for n in seen.values()), seen

    # Each play (from its /episode on) serves its recording's poses, in
    # order, each /tf after the /step of its pose.
    plays = []
    for m in received:
        if m["topic"] == "/episode":
            info = json.loads(base64.b64decode(m["data"]))
            plays.append((info["planner"], [], []))
        elif plays and m["topic"] == "/step":
            plays[-1][1].append(json.loads(base64.b64decode(m["data"])))
        elif plays and m["topic"] == "/tf":
            plays[-1][2].append((len(plays[-1][1]) - 1, m["decoded"]))
    assert [p[0] for p in plays][:1] == ["dwa"] and "clairvoyant" in [p[0] for p in plays], [p[0] for p in plays]
    # Both recordings were served for at least COUNT steps.
    for planner in steps:
        assert max(len(p[2]) for p in plays if p[0] == planner) >= COUNT, planner
    for planner, served_steps, tfs in plays:
        want = steps[planner]
        assert served_steps == want[: len(served_steps)], planner
        assert [i for i, _ in tfs] == list(range(len(tfs))), planner
        for i, tf in tfs:
            pose = want[i]["pose"]
            assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "base_link")
            assert math.isclose(tf.translation.x, pose["x"], abs_tol=1e-6), (planner, i)
            assert math.isclose(tf.translation.y, pose["y"], abs_tol=1e-6), (planner, i)
            d = yaw(tf.rotation) - pose["theta"]
            assert abs(math.remainder(d, 2 * math.pi)) < 1e-5, (planner, i)
