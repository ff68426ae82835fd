"""A recording's Foxglove topics, decoded by a third-party protobuf decoder
(`mcap-protobuf-support`, from the descriptors the file carries), against
the JSON schemas Foxglove publishes in the npm package `@foxglove/schemas`.

The package is installed by `.ci/run` (conftest.NPM_INSTALL); elsewhere
the test is skipped with the command to run, unless TD3DWA_REQUIRE_ALL is
set."""

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import td3dwa
from conftest import published_schemas, strict, to_json

TOPICS = {
    "/tf": "FrameTransform",
    "/scan": "LaserScan",
    "/scene": "SceneUpdate",
    "/path/global": "PosesInFrame",
    "/path/driven": "PosesInFrame",
    "/predictions": "SceneUpdate",
}


@pytest.mark.parametrize("planner", ["dwa", "td3-dwa", "teb", "search"])
def test_the_foxglove_topics_follow_foxglove_s_published_schemas(tmp_path, planner):
    schemas = published_schemas()
    td3dwa.bench(scenarios=["room-10x15"], planners=[planner], episodes=1, seed_start=7, record=str(tmp_path))
    path = tmp_path / f"room-10x15-seed7-{planner}.mcap"
    validators = {
        topic: jsonschema.Draft7Validator(strict(schemas[name])) for topic, name in TOPICS.items()
    }
    seen = {t: 0 for t in TOPICS}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages(topics=list(TOPICS)):
            assert schema.name == "foxglove." + TOPICS[channel.topic]
            assert schema.encoding == channel.message_encoding == "protobuf"
            errors = list(validators[channel.topic].iter_errors(to_json(decoded)))
            assert not errors, f"{channel.topic}: {errors[0].message} at {list(errors[0].path)}"
            seen[channel.topic] += 1
    _, steps, _ = __import__("conftest").read_recording(path)
    assert seen["/tf"] == seen["/scan"] == len(steps)
    assert seen["/scene"] == len(steps) + 1 and seen["/path/global"] == 1 and seen["/path/driven"] >= 1
    # The predicted futures: a scene per step from a planner that
    # predicts, none from the others.
    assert seen["/predictions"] == (len(steps) if planner == "search" else 0)


def test_the_strict_schema_catches_a_wrong_message():
    """The check above can fail: a message with a field of the wrong type
    or name is refused."""
    schemas = published_schemas()
    v = jsonschema.Draft7Validator(strict(schemas["FrameTransform"]))
    good = {
        "timestamp": {"sec": 1, "nsec": 0}, "parent_frame_id": "world", "child_frame_id": "base_link",
        "translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    }
    assert not list(v.iter_errors(good))
    assert list(v.iter_errors({**good, "timestamp": "1970-01-01T00:00:01Z"}))
    assert list(v.iter_errors({**good, "frame": "world"}))
    assert list(v.iter_errors({k: good[k] for k in good if k != "rotation"}))
