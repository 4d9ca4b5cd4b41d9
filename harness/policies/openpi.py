"""Policies served over openpi's websocket protocol: the policy id ``openpi:HOST:PORT`` and ``harness policies serve``.

The protocol (openpi's ``WebsocketPolicyServer`` / ``openpi_client.WebsocketClientPolicy``): the client opens a
websocket at ``ws://HOST:PORT``; the server's first message is its metadata (a dict); then each message the
client sends is one observation, a dict packed with openpi-client's msgpack-numpy (arrays as raw bytes with
dtype and shape, never pickles), and the server answers with a dict holding ``"actions"``, an action chunk
``(H, A)``. A server that fails sends the error as a text message and closes the connection.

An observation is built from what the harness has at each chunk boundary, as the ``OpenpiMapping`` says:
each view the policy sees under its key (uint8 ``(H, W, 3)``, e.g. ``observation/image``), the instruction
under the prompt key, and the proprio state under the state key where the mapping has one (the simulator's
run has it; a world model's imagined frames do not, so a policy that needs it cannot run in the closed loop
and is refused by name). The returned chunk is cut to the harness's Δ steps and ``action_dim`` dimensions
(openpi models pad their actions to a common width) and mapped to the simulator's units by
``action_scale``/``action_offset``. A harness server publishes its mapping in its metadata, so a harness
client needs no mapping file; against any other server the user declares one (TOML) and the client checks
it against whatever the server's metadata says about the same things.

Only the address given is ever contacted: the connection ignores proxy settings of the environment
(websockets >= 15 would otherwise follow ``HTTP_PROXY``). Every failure is a ``PolicyServerError`` naming the
host, port, the episode where it happened and what was expected.
"""

from __future__ import annotations

import dataclasses
import re
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.errors import ConfigError, HarnessError
from harness.policies.base import Observation, Policy

PREFIX = "openpi:"
#: ``openpi:HOST:PORT`` or ``openpi:HOST:PORT=MAPPING.toml`` (the mapping file is the source, not the id)
POLICY_ID = re.compile(r"^openpi:(?P<host>[A-Za-z0-9_.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})$")
#: the metadata key under which a harness server publishes its mapping and policy identity
METADATA_KEY = "harness"
CONNECT_TIMEOUT_S = 10.0
INFER_TIMEOUT_S = 120.0


class PolicyServerError(HarnessError):
    """A policy server is down, slow, died, or answered something other than what the mapping expects."""


def is_remote_policy_id(spec: str) -> bool:
    return spec.startswith(PREFIX)


def split_remote_spec(spec: str) -> tuple[str, str | None]:
    """``"openpi:HOST:PORT[=MAPPING.toml]"`` -> (policy id, mapping path or None), checked."""
    pid, _, mapping = spec.partition("=")
    m = POLICY_ID.match(pid)
    if not m or not 0 < int(m["port"]) < 65536:
        raise ConfigError(f"policy {spec!r}: expected openpi:HOST:PORT or openpi:HOST:PORT=MAPPING.toml, e.g. "
                          "openpi:127.0.0.1:8000")
    return pid, (mapping or None)


def address(policy_id: str) -> tuple[str, int]:
    m = POLICY_ID.match(policy_id)
    if not m:
        raise ConfigError(f"policy {policy_id!r}: not an openpi:HOST:PORT id")
    return m["host"].strip("[]"), int(m["port"])


@dataclass(frozen=True)
class OpenpiMapping:
    """How a harness observation becomes a server's observation dict, and its answer an action chunk."""

    #: harness view -> observation key (uint8 (H, W, 3) each), e.g. {"corner": "observation/image"}
    image_keys: dict[str, str] = field(default_factory=lambda: {"corner": "observation/image"})
    prompt_key: str = "prompt"
    #: the proprio state's key, or "" when the policy sees images and the instruction only
    state_key: str = ""
    actions_key: str = "actions"
    #: the steps of each returned chunk that run (the harness's Δ); the chunk may be longer
    chunk: int = 4
    #: the action width the simulator takes; a wider answer is cut to its first ``action_dim`` dimensions
    action_dim: int = 4
    #: simulator action = answer * action_scale + action_offset, per dimension (empty: the answer as it is)
    action_scale: tuple[float, ...] = ()
    action_offset: tuple[float, ...] = ()
    #: the image side the server expects (frames are resized to it; 0: the harness's resolution as it is)
    image_size: int = 0

    def __post_init__(self) -> None:
        checks = [(bool(self.image_keys) and all(isinstance(k, str) and k for k in self.image_keys.values()),
                   "image_keys", "a non-empty table view = key"),
                  (self.chunk >= 1, "chunk", ">= 1"), (self.action_dim >= 1, "action_dim", ">= 1"),
                  (len(self.action_scale) in (0, self.action_dim), "action_scale", f"empty or {self.action_dim} numbers"),
                  (len(self.action_offset) in (0, self.action_dim), "action_offset",
                   f"empty or {self.action_dim} numbers"),
                  (self.image_size >= 0, "image_size", ">= 0")]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"openpi mapping: {key} must be {expected}, got {getattr(self, key)!r}")

    @property
    def views(self) -> tuple[str, ...]:
        return tuple(self.image_keys)

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "action_scale": list(self.action_scale),
                "action_offset": list(self.action_offset)}

    @classmethod
    def from_json(cls, doc: dict, where: str) -> "OpenpiMapping":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(known)}")
        doc = dict(doc)
        for k in ("action_scale", "action_offset"):
            if k in doc:
                doc[k] = tuple(float(x) for x in doc[k])
        if "image_keys" in doc and not isinstance(doc["image_keys"], dict):
            raise ConfigError(f"{where}: image_keys must be a table view = key")
        try:
            return cls(**doc)
        except TypeError as e:
            raise ConfigError(f"{where}: {e}") from None

    @classmethod
    def load(cls, path: str | Path) -> "OpenpiMapping":
        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such openpi mapping file") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML ({e})") from None
        return cls.from_json(doc, str(path))

    def observation(self, images: dict[str, np.ndarray], instruction: str, state: np.ndarray | None) -> dict:
        """One observation dict for the server."""
        obs = {key: _resize(np.ascontiguousarray(images[v]), self.image_size) for v, key in self.image_keys.items()}
        obs[self.prompt_key] = instruction
        if self.state_key:
            if state is None:
                raise ConfigError(f"openpi mapping: state_key {self.state_key!r} asks for the proprio state, which "
                                  "imagined frames do not have (a world model imagines images only); such a policy "
                                  "can be ranked by policy-replay, not in the closed loop")
            obs[self.state_key] = np.asarray(state, dtype=np.float32)
        return obs

    def actions(self, answer: dict, where: str) -> np.ndarray:
        """The chunk ``(chunk, action_dim)`` float32 in the simulator's units from a server's answer."""
        if not isinstance(answer, dict) or self.actions_key not in answer:
            keys = sorted(answer) if isinstance(answer, dict) else type(answer).__name__
            raise PolicyServerError(f"{where}: expected a dict with {self.actions_key!r}, got {keys}")
        a = np.asarray(answer[self.actions_key])
        if a.ndim == 1 and self.chunk == 1:
            a = a[None]
        if a.ndim != 2 or a.shape[0] < self.chunk or a.shape[1] < self.action_dim or a.dtype.kind not in "fiu":
            raise PolicyServerError(f"{where}: expected {self.actions_key!r} of shape (>= {self.chunk}, >= "
                                    f"{self.action_dim}) numbers, got {a.dtype} {a.shape}")
        a = a[:self.chunk, :self.action_dim].astype(np.float32)
        if self.action_scale:
            a = a * np.asarray(self.action_scale, np.float32)
        if self.action_offset:
            a = a + np.asarray(self.action_offset, np.float32)
        if not np.all(np.isfinite(a)):
            raise PolicyServerError(f"{where}: the action chunk holds NaN or inf")
        return a


def _resize(frame: np.ndarray, side: int) -> np.ndarray:
    if not side or frame.shape[:2] == (side, side):
        return frame
    import cv2

    return cv2.resize(frame, (side, side), interpolation=cv2.INTER_AREA if side < frame.shape[0] else cv2.INTER_LINEAR)


def check_against_metadata(mapping: OpenpiMapping, metadata: dict, where: str) -> None:
    """Refuse a mapping that contradicts what the server's metadata says (a harness server says everything;
    another server whatever it says: openpi's ``action_horizon``, ``action_dim`` where present)."""
    published = metadata.get(METADATA_KEY, {}).get("mapping") if isinstance(metadata.get(METADATA_KEY), dict) else None
    problems = []
    if published:
        theirs = OpenpiMapping.from_json(published, f"{where}: the server's metadata")
        for f in ("image_keys", "prompt_key", "state_key", "actions_key", "action_dim"):
            if getattr(theirs, f) != getattr(mapping, f):
                problems.append(f"{f}: the server says {getattr(theirs, f)!r}, the mapping {getattr(mapping, f)!r}")
        if theirs.chunk < mapping.chunk:
            problems.append(f"chunk: the server answers {theirs.chunk} steps, the mapping runs {mapping.chunk}")
    horizon = metadata.get("action_horizon")
    if isinstance(horizon, int) and horizon < mapping.chunk:
        problems.append(f"action_horizon: the server answers {horizon} steps, the mapping runs {mapping.chunk}")
    if problems:
        raise PolicyServerError(f"{where}: the mapping does not fit the server: " + "; ".join(problems))


class OpenpiPolicy(Policy):
    """A policy on an openpi websocket server (``openpi:HOST:PORT``): one connection, one ``infer`` per session
    and chunk. ``episode`` (set by the caller) names where a failure happened."""

    def __init__(self, policy_id: str, mapping: OpenpiMapping | None = None, connect_timeout_s: float | None = None,
                 infer_timeout_s: float | None = None) -> None:
        self.name = policy_id
        self.host, self.port = address(policy_id)
        self.connect_timeout_s = CONNECT_TIMEOUT_S if connect_timeout_s is None else connect_timeout_s
        self.infer_timeout_s = INFER_TIMEOUT_S if infer_timeout_s is None else infer_timeout_s
        self.episode = ""
        self.episodes: list[str] = []  # the sessions' episode keys of the next act_batch (set by the worker)
        self._ws = None
        self.metadata = self._connect()
        if mapping is None:
            published = self.metadata.get(METADATA_KEY, {}).get("mapping") if isinstance(
                self.metadata.get(METADATA_KEY), dict) else None
            if not published:
                self.close()
                raise ConfigError(f"policy {policy_id}: the server publishes no harness mapping in its metadata; "
                                  f"declare one: --policies {policy_id}=MAPPING.toml (docs/real_data.md)")
            mapping = OpenpiMapping.from_json(published, f"{self._where()}: the server's metadata")
        check_against_metadata(mapping, self.metadata, self._where())
        self.mapping = mapping
        self.views = mapping.views
        self.chunk, self.action_dim = mapping.chunk, mapping.action_dim

    def _where(self) -> str:
        at = f", episode {self.episode}" if self.episode else ""
        return f"policy server {self.name} (ws://{self.host}:{self.port}{at})"

    def _connect(self) -> dict:
        from openpi_client import msgpack_numpy
        from websockets.sync.client import connect

        uri = f"ws://{self.host}:{self.port}"
        t0 = time.monotonic()
        while True:
            try:
                # proxy=None: only this address is contacted, whatever HTTP(S)_PROXY says
                # legacy=True: a connection kept across calls rather than one context (websockets >= 17)
                self._ws = connect(uri, compression=None, max_size=None, proxy=None,
                                   open_timeout=self.connect_timeout_s, legacy=True)
                break
            except (OSError, TimeoutError) as e:
                if time.monotonic() - t0 >= self.connect_timeout_s:
                    raise PolicyServerError(f"{self._where()}: no server answered within {self.connect_timeout_s:.0f} s "
                                            f"({type(e).__name__}: {e}); is `harness policies serve` (or the openpi "
                                            "server) running there?") from None
                time.sleep(0.2)
            except Exception as e:  # noqa: BLE001 -- a handshake refused (not a websocket server, HTTP error)
                raise PolicyServerError(f"{self._where()}: the websocket handshake failed "
                                        f"({type(e).__name__}: {e})") from None
        try:
            first = self._ws.recv(timeout=self.connect_timeout_s)
        except Exception as e:  # noqa: BLE001
            self.close()
            raise PolicyServerError(f"{self._where()}: sent no metadata after connecting ({type(e).__name__}: "
                                    f"{e}); expected openpi's handshake (a packed dict first)") from None
        if isinstance(first, str):
            self.close()
            raise PolicyServerError(f"{self._where()}: sent text instead of its metadata: {first[:500]}")
        metadata = msgpack_numpy.unpackb(first)
        if not isinstance(metadata, dict):
            self.close()
            raise PolicyServerError(f"{self._where()}: its metadata is a {type(metadata).__name__}, expected a dict")
        return metadata

    def infer(self, obs: dict) -> dict:
        from openpi_client import msgpack_numpy
        from websockets.exceptions import ConnectionClosed

        if self._ws is None:
            raise PolicyServerError(f"{self._where()}: the connection is closed")
        try:
            self._ws.send(msgpack_numpy.packb(obs))
            answer = self._ws.recv(timeout=self.infer_timeout_s)
        except TimeoutError:
            self.close()
            raise PolicyServerError(f"{self._where()}: no answer within {self.infer_timeout_s:.0f} s") from None
        except ConnectionClosed as e:
            self.close()
            raise PolicyServerError(f"{self._where()}: the server closed the connection ({e})") from None
        except OSError as e:
            self.close()
            raise PolicyServerError(f"{self._where()}: the connection failed ({type(e).__name__}: {e})") from None
        if isinstance(answer, str):  # openpi's servers send their error as text, then close
            self.close()
            raise PolicyServerError(f"{self._where()}: the server failed:\n{answer[-2000:]}")
        return msgpack_numpy.unpackb(answer)

    # ---- the harness's policy interface ------------------------------------------------------------------
    def act_batch(self, frames: dict[str, np.ndarray], instructions: list[str], states=None) -> np.ndarray:
        """Action chunks float32 ``(B, Δ, A)``: one ``infer`` per session (a server takes one observation)."""
        missing = [v for v in self.views if v not in frames]
        if missing:
            raise ConfigError(f"policy {self.name}: needs view(s) {missing}, got {sorted(frames)}")
        out = []
        for i, instruction in enumerate(instructions):
            self.episode = self.episodes[i] if i < len(self.episodes) else ""
            obs = self.mapping.observation({v: frames[v][i] for v in self.views}, instruction,
                                           None if states is None else states[i])
            out.append(self.mapping.actions(self.infer(obs), self._where()))
        return np.stack(out) if out else np.zeros((0, self.chunk, self.action_dim), np.float32)

    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        return self.act_batch({v: obs.images[v][None] for v in self.views}, [instruction],
                              None if obs.state is None else [obs.state])[0]

    def identity(self) -> dict:
        """What the run's fingerprint and the real store key record: address, mapping and the server's
        metadata digest (a harness server's metadata holds its policy's weights digest)."""
        import hashlib
        import json

        meta = json.dumps(self.metadata, sort_keys=True, default=str)
        return {"id": self.name, "kind": "openpi", "mapping": self.mapping.to_json(),
                "server_metadata_sha256": hashlib.sha256(meta.encode()).hexdigest()[:16],
                **({"policy": self.metadata[METADATA_KEY].get("policy")}
                   if isinstance(self.metadata.get(METADATA_KEY), dict) else {})}

    def close(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001 -- already gone
                pass
            self._ws = None


def connect_policy(spec: str) -> OpenpiPolicy:
    """The policy behind ``openpi:HOST:PORT[=MAPPING.toml]``."""
    pid, mapping = split_remote_spec(spec)
    return OpenpiPolicy(pid, OpenpiMapping.load(mapping) if mapping else None)


# ---- serving the harness's own policies ------------------------------------------------------------------------
def harness_metadata(policy, mapping: OpenpiMapping) -> dict:
    """What a harness server sends first: its mapping (a harness client needs no mapping file), the policy's
    identity (its weights digest: the client's real store is keyed by it) and openpi's ``action_horizon``."""
    from harness.data.shards import sha256_file

    ident = {"id": policy.name, "architecture": getattr(policy, "architecture", None)}
    if getattr(policy, "directory", None) is not None:
        ident["weights_sha256"] = sha256_file(Path(policy.directory) / "policy.safetensors")
    return {METADATA_KEY: {"mapping": mapping.to_json(), "policy": ident}, "action_horizon": mapping.chunk}


def mapping_for(policy) -> OpenpiMapping:
    """The mapping a harness server publishes for one of the harness's learned policies: each of its views under
    ``observation/<view>``, at its resolution, the instruction as the prompt, no state."""
    return OpenpiMapping(image_keys={v: f"observation/{v}" for v in policy.views}, prompt_key="prompt", state_key="",
                         actions_key="actions", chunk=policy.chunk, action_dim=policy.action_dim,
                         image_size=policy.resolution)


def serve_policy(policy, host: str = "127.0.0.1", port: int = 8000, ready=None, say=print) -> None:
    """Serve ``policy`` (a ``LearnedPolicy``) over openpi's protocol until interrupted (or ``ready``'s server is
    shut down: ``ready(server)`` is called once it listens). Each connection gets the metadata, then one chunk
    per observation; an observation that does not fit gets the error as text and the connection is closed, as
    openpi's server does."""
    import traceback

    from openpi_client import msgpack_numpy
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.server import serve

    mapping = mapping_for(policy)
    metadata = harness_metadata(policy, mapping)
    keys = {key: v for v, key in mapping.image_keys.items()}

    def handler(ws) -> None:
        ws.send(msgpack_numpy.packb(metadata))
        while True:
            try:
                message = ws.recv()
            except ConnectionClosed:
                return
            try:
                obs = msgpack_numpy.unpackb(message)
                missing = [k for k in (*keys, mapping.prompt_key) if k not in obs]
                if missing:
                    raise ConfigError(f"observation: missing key(s) {missing}; this server expects {sorted(keys)} "
                                      f"and {mapping.prompt_key!r}")
                frames = {v: np.array(obs[k], dtype=np.uint8)[None] for k, v in keys.items()}  # writable copies
                chunk = policy.act_batch(frames, [str(obs[mapping.prompt_key])])[0]
                ws.send(msgpack_numpy.packb({mapping.actions_key: chunk}))
            except ConnectionClosed:
                return
            except Exception:  # noqa: BLE001 -- the client is told, then the connection ends (openpi's behaviour)
                ws.send(traceback.format_exc())
                ws.close(code=1011, reason="policy error")
                return

    with serve(handler, host, port, compression=None, max_size=None) as server:
        say(f"serving policy {policy.name} over openpi's websocket protocol at ws://{host}:{server.socket.getsockname()[1]} "
            f"(views {', '.join(policy.views)}, chunks of {policy.chunk}); Ctrl-C stops")
        if ready is not None:
            ready(server)
        server.serve_forever()
