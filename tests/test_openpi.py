"""Policies over openpi's websocket protocol, on loopback: the harness's own server against openpi-client's
client, ``openpi:HOST:PORT`` in policy evaluation equal to the in-process policy, and the named failures
(server down, a server that dies mid-run, then resume; a wrong answer)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from harness.errors import ConfigError


@pytest.fixture(scope="module")
def trained(suite_dataset, smoke_profile):
    from harness.data.reader import DatasetReader
    from harness.policies.learned import policy_root, trained_policy_ids
    from harness.policies.training import train_policies

    reader = DatasetReader(suite_dataset)
    train_policies(smoke_profile, reader, show_progress=False, say=lambda *_: None)
    root = policy_root(smoke_profile.name, reader.recipe_hash)
    return reader, root, trained_policy_ids(root)


class Server:
    """``serve_policy`` on a free loopback port, in a thread, until ``stop``."""

    def __init__(self, policy, port: int = 0) -> None:
        from harness.policies.openpi import serve_policy

        self._ready = threading.Event()
        self._server = None

        def ready(server):
            self._server = server
            self._ready.set()

        self._thread = threading.Thread(target=serve_policy, args=(policy, "127.0.0.1", port, ready, lambda *_: None),
                                        daemon=True)
        self._thread.start()
        assert self._ready.wait(10), "the server did not start"
        self.port = self._server.socket.getsockname()[1]
        self.id = f"openpi:127.0.0.1:{self.port}"

    def stop(self) -> None:
        self._server.shutdown()
        self._thread.join(10)


class FailsAfter:
    """A learned policy that raises on its ``n``-th chunk (a server that dies mid-run), or answers a wrong shape."""

    def __init__(self, policy, n: int, wrong_shape: bool = False) -> None:
        self.policy, self.n, self.calls, self.wrong_shape = policy, n, 0, wrong_shape
        for k in ("name", "views", "chunk", "action_dim", "resolution", "architecture", "directory"):
            setattr(self, k, getattr(policy, k))

    def act_batch(self, frames, instructions, states=None):
        self.calls += 1
        if self.wrong_shape:
            return np.zeros((1, self.chunk - 1, self.action_dim), np.float32)
        if self.calls >= self.n:
            raise RuntimeError("the policy process died")
        return self.policy.act_batch(frames, instructions)


def _run(tmp_path, profile, dataset, policies, **kw):
    from harness.policy_eval.runner import run_policy_suite

    return run_policy_suite("policy-eval", profile=profile, dataset=dataset, out=tmp_path / "run",
                            show_progress=False, say=lambda *_: None, models=["oracle", "copy-last"],
                            policies=policies, **kw)


def _records(run):
    return [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]


def test_openpi_client_talks_to_the_harness_server(trained):
    """openpi-client's own ``WebsocketClientPolicy`` (the package from PyPI): the metadata handshake, then one
    chunk per observation, bitwise the in-process policy's."""
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    from harness.policies.learned import load_policy

    reader, root, ids = trained
    policy = load_policy(root / ids[-1])
    server = Server(policy)
    try:
        client = WebsocketClientPolicy("127.0.0.1", server.port)
        meta = client.get_server_metadata()
        assert meta["action_horizon"] == policy.chunk
        assert meta["harness"]["policy"]["id"] == policy.name and len(meta["harness"]["policy"]["weights_sha256"]) == 64
        ep = reader.load_episode(reader.episodes(split="test")[0], views=policy.views)
        frame = ep.frames[policy.views[0]][0]
        answer = client.infer({f"observation/{policy.views[0]}": frame, "prompt": ep.instruction})
        np.testing.assert_array_equal(answer["actions"],
                                      policy.act_batch({policy.views[0]: frame[None]}, [ep.instruction])[0])
        # an observation without the image: the error comes back as text and the connection closes
        with pytest.raises(RuntimeError, match="missing key"):
            client.infer({"prompt": ep.instruction})
    finally:
        server.stop()


def test_served_policies_rank_as_the_in_process_ones(trained, smoke_profile, suite_dataset, tmp_path):
    """policy-eval with ``openpi:127.0.0.1:PORT`` policies: the same real and imagined outcome, episode by
    episode, as the same policies loaded in the process."""
    from harness.policies.learned import load_policy
    from harness.results import RunResult

    reader, root, ids = trained
    chosen = ids[-2:]
    servers = [Server(load_policy(root / p)) for p in chosen]
    try:
        remote = _run(tmp_path / "remote", smoke_profile, suite_dataset, [s.id for s in servers])
    finally:
        for s in servers:
            s.stop()
    local = _run(tmp_path / "local", smoke_profile, suite_dataset, chosen)
    to_local = {s.id: p for s, p in zip(servers, chosen)}
    fields = ("success", "imagined_success", "real_progress", "progress")
    r = {(to_local[x["policy"]], x["model"], x["episode"]): [x.get(f) for f in fields] for x in _records(remote)}
    loc = {(x["policy"], x["model"], x["episode"]): [x.get(f) for f in fields] for x in _records(local)}
    assert r == loc and len(r) == 2 * 2 * 4
    res = RunResult.load(remote)
    assert res.policies[servers[0].id]["kind"] == "openpi"
    assert res.policies[servers[0].id]["policy"]["id"] == chosen[0]


def test_a_server_that_is_down_is_named(trained, smoke_profile, suite_dataset, tmp_path, monkeypatch):
    import socket

    import harness.policies.openpi as openpi

    monkeypatch.setattr(openpi, "CONNECT_TIMEOUT_S", 1.0)
    ports = []
    for _ in range(2):
        with socket.socket() as s:  # ports nothing listens on
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    with pytest.raises(openpi.PolicyServerError, match=rf"ws://127.0.0.1:{ports[0]}\): no server answered within 1 s"):
        _run(tmp_path, smoke_profile, suite_dataset, [f"openpi:127.0.0.1:{p}" for p in ports])
    with pytest.raises(ConfigError, match="expected openpi:HOST:PORT"):
        _run(tmp_path, smoke_profile, suite_dataset, ["openpi:127.0.0.1", "openpi:x:1"])


def test_a_server_that_dies_mid_run_is_named_then_the_run_resumes(trained, smoke_profile, suite_dataset, tmp_path):
    """The first policy's server fails on a chunk of the copy-last closed loop (the simulator's run and the
    oracle's finished): a named error with the episode; a new server on the same port, and the run carries on
    without repeating a finished episode."""
    from harness.policies.learned import load_policy
    from harness.policies.openpi import PolicyServerError

    reader, root, ids = trained
    policies = [load_policy(root / p) for p in ids[-2:]]
    steady = Server(policies[1])
    # real (4 episodes x up to 25 chunks) and oracle rollouts run first; then copy-last: fail inside it
    n_chunks = sum(e.n_chunks for e in _episodes(reader, smoke_profile))
    dying = Server(FailsAfter(policies[0], 2 * n_chunks + 3))
    try:
        with pytest.raises(PolicyServerError, match=rf"(?s){dying.id} \(ws://127.0.0.1:{dying.port}, episode "
                                                    r".+\): the server failed:.*the policy process died"):
            _run(tmp_path, smoke_profile, suite_dataset, [dying.id, steady.id])
        dying.stop()
        done = _records(tmp_path / "run")
        assert done and len({(r["model"], r["key"]) for r in done}) == len(done)
        again = Server(policies[0], port=dying.port)  # the same address: the same policy id
        try:
            _run(tmp_path, smoke_profile, suite_dataset, [dying.id, steady.id])
        finally:
            again.stop()
    finally:
        steady.stop()
    recs = _records(tmp_path / "run")
    assert recs[:len(done)] == done  # nothing finished was imagined again
    assert len({(r["model"], r["key"]) for r in recs}) == len(recs) == 2 * 2 * 4


def test_a_wrong_answer_is_named_with_what_was_expected(trained, smoke_profile, suite_dataset, tmp_path):
    from harness.policies.learned import load_policy
    from harness.policies.openpi import PolicyServerError

    reader, root, ids = trained
    policy = load_policy(root / ids[-1])
    bad, good = Server(FailsAfter(policy, 10 ** 9, wrong_shape=True)), Server(policy)
    try:
        with pytest.raises(PolicyServerError, match=r"expected 'actions' of shape \(>= 4, >= 4\) numbers, got "
                                                    r"float32 \(3, 4\)"):
            _run(tmp_path, smoke_profile, suite_dataset, [bad.id, good.id])
    finally:
        bad.stop()
        good.stop()


def test_mapping_files_are_checked_against_the_server(tmp_path):
    from harness.policies.openpi import OpenpiMapping, PolicyServerError, check_against_metadata

    path = tmp_path / "pi0.toml"
    path.write_text('prompt_key = "prompt"\nstate_key = "observation/state"\nchunk = 4\naction_dim = 7\n'
                    'image_size = 224\naction_scale = [1, 1, 1, 1, 1, 1, 1]\n'
                    '[image_keys]\ncorner = "observation/image"\ngripperPOV = "observation/wrist_image"\n')
    m = OpenpiMapping.load(path)
    assert m.views == ("corner", "gripperPOV") and m.image_size == 224
    check_against_metadata(m, {"action_horizon": 10}, "server")
    with pytest.raises(PolicyServerError, match="action_horizon: the server answers 2 steps, the mapping runs 4"):
        check_against_metadata(m, {"action_horizon": 2}, "server")
    with pytest.raises(ConfigError, match="state_key 'observation/state' asks for the proprio state"):
        m.observation({"corner": np.zeros((8, 8, 3), np.uint8), "gripperPOV": np.zeros((8, 8, 3), np.uint8)},
                      "open the drawer", None)
    obs = m.observation({"corner": np.zeros((8, 8, 3), np.uint8), "gripperPOV": np.zeros((8, 8, 3), np.uint8)},
                        "open the drawer", np.arange(3.0))
    assert obs["observation/image"].shape == (224, 224, 3) and obs["observation/state"].dtype == np.float32
    chunk = m.actions({"actions": np.ones((10, 32))}, "server")  # openpi pads actions to 32 dims
    assert chunk.shape == (4, 7)
    (tmp_path / "bad.toml").write_text('chunk = 0\n[image_keys]\ncorner = "observation/image"\n')
    with pytest.raises(ConfigError, match="chunk must be >= 1"):
        OpenpiMapping.load(tmp_path / "bad.toml")
    (tmp_path / "typo.toml").write_text('promt_key = "x"\n')
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['promt_key'\]"):
        OpenpiMapping.load(tmp_path / "typo.toml")


def _episodes(reader, profile):
    from harness.policy_eval.runner import _episodes as episodes

    return episodes(reader, reader.config["env"], profile.policies, profile.eval.chunk)
