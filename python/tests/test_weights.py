"""`launch export`'s safetensors, loaded with numpy alone, compute what the
Rust policy computes."""

import subprocess

import numpy as np
import pytest
from safetensors.numpy import load, load_file, safe_open

import td3dwa
from conftest import ROOT


def mlp(t, net, x, last):
    """Three `nn.Linear` layers (weight [out, in]) with ReLU between."""
    for k in (1, 2, 3):
        x = x @ t[f"{net}.l{k}.weight"].T + t[f"{net}.l{k}.bias"]
        x = np.maximum(x, 0) if k < 3 else last(x)
    return x


def states(rows, dims, seed, train):
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, size=(rows, dims)).astype(np.float32)
    # And observations as the simulator gives them, encoded as the policy
    # was trained.
    env = td3dwa.NavEnv("room-10x15", train_config=str(ROOT / "launch" / "train" / train))
    real = [env.reset(seed=e)[0] for e in range(8)]
    return np.concatenate([s, np.stack(real)]).astype(np.float32)


def test_the_exported_actor_reproduces_the_rust_actor(tmp_path, launch_bin):
    out = tmp_path / "td3.safetensors"
    r = subprocess.run([str(launch_bin), "export", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    t = load_file(str(out))
    policy = td3dwa.Policy("td3")
    x = states(64, t["actor.l1.weight"].shape[1], 0, "td3.toml")
    want = policy.outputs(x)
    got = mlp(t, "actor", x.astype(np.float64), np.tanh)
    assert got.shape == want.shape == (72, 2)
    assert np.abs(got - want).max() < 1e-5
    with safe_open(str(out), "np") as f:
        meta = f.metadata()
    assert meta["kind"] == "td3" and meta["format"] == "1"
    # The package gives the same tensors as the command (the metadata's
    # order in the file may differ).
    again = load(policy.safetensors())
    assert again.keys() == t.keys()
    assert all(np.array_equal(again[k], t[k]) for k in t)


def test_the_exported_dqn_reproduces_the_rust_q_values(tmp_path, launch_bin):
    out = tmp_path / "dqn.safetensors"
    r = subprocess.run([str(launch_bin), "export", "--policy", "dqn", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    t = load_file(str(out))
    x = states(64, t["q.l1.weight"].shape[1], 1, "dqn.toml")
    want = td3dwa.Policy("dqn").outputs(x)
    got = mlp(t, "q", x.astype(np.float64), lambda y: y)
    assert np.abs(got - want).max() < 1e-5 * max(1.0, np.abs(want).max())


def test_a_bad_weights_folder_is_a_clear_error(tmp_path, launch_bin):
    (tmp_path / "td3.policy").write_bytes(b"not a policy")
    r = subprocess.run([str(launch_bin), "export", "--weights", str(tmp_path), "--out",
                        str(tmp_path / "x.safetensors")], capture_output=True, text=True)
    assert r.returncode != 0
    assert "td3.policy" in r.stderr
    assert not (tmp_path / "x.safetensors").exists()


def _with_header(policy: bytes, old: str, new: str) -> bytes:
    """A policy file with `old` replaced by `new` in its TOML header (the
    header's length line rewritten to match)."""
    magic, length, rest = policy.split(b"\n", 2)
    header, body = rest[: int(length)], rest[int(length):]
    assert old.encode() in header, header[:200]
    header = header.replace(old.encode(), new.encode(), 1)
    return magic + b"\n" + str(len(header)).encode() + b"\n" + header + body


@pytest.mark.parametrize("old,new,named", [
    ("obs_dim = 61", "obs_dim = 4000000000", "obs_dim"),
    ("hidden = 128", "hidden = 3000000000", "hidden"),
    ("sectors = 36", "sectors = 100000000", "sectors"),
    ("len = ", "len = 99999999999999", "truncated"),
])
def test_a_malicious_policy_file_is_a_value_error(tmp_path, old, new, named):
    """A policy file whose header asks for a huge network (or claims more
    bytes than it has) raises ValueError naming the problem; before its
    sizes were checked, the allocation aborted the interpreter."""
    shipped = (ROOT / "weights" / "td3.policy").read_bytes()
    (tmp_path / "td3.policy").write_bytes(_with_header(shipped, old, new))
    with pytest.raises(ValueError, match=named):
        td3dwa.Policy("td3", weights=str(tmp_path))
