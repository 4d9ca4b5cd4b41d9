"""Learned image-based policies: the views a policy sees + the instruction -> an action chunk ``(Δ, A)``.

A world model returns images, not simulator states, so the policies that the policy-evaluation suites rank see
frames only (``PolicyConfig.views``, the third-person view by default) — the same frames whether they come from
the simulator (real success) or from a world model (imagined success). ``harness policies train`` trains the
family (``harness.policies.training``); each saved snapshot is a policy with an id (``bc-cnn@600``,
``alexnet-mlp@3000``) in ``policy_root(profile, dataset recipe hash)/<id>/``: ``policy.safetensors`` (its weights) and
``policy.json`` (architecture, config, vocabulary, views, chunk, the update it was saved at, the dataset it was
trained on). ``load_policy(directory)`` reads one back; nothing there is ever unpickled.

``LearnedPolicy.act_batch`` acts for a batch of sessions (the closed loop steps many imagined rollouts together),
computing each observation's chunk on its own; ``act`` is the one-observation ``Policy`` interface on top of it.
Acting is deterministic and batch-invariant: the same frame gives the same chunk bit for bit, alone or in any
batch (no sampling, eval mode), so a policy acts alike in the simulator and in imagination.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from harness.errors import CheckpointError, ConfigError
from harness.policies.base import Observation, Policy

POLICIES = "policies"  # the cache folder of trained policies, beside the world models' checkpoints
WEIGHTS = "policy"  # the checkpoint stem (harness.checkpoints)
#: the architectures, by the name a policy id starts with
ARCHITECTURES = ("bc-cnn", "alexnet-mlp")
POLICY_ID = re.compile(r"^(?P<family>[a-z][a-z0-9-]*)@(?P<step>\d+)$")


def policy_root(profile: str, recipe_hash: str) -> Path:
    """Where the trained policies of a profile and dataset live (one folder per policy id)."""
    from harness.paths import CHECKPOINTS, default_cache

    return default_cache() / CHECKPOINTS / POLICIES / f"{profile}-{recipe_hash}"


def parse_policy_id(policy_id: str) -> tuple[str, int]:
    """``"bc-cnn@600"`` -> ``("bc-cnn", 600)``; ``ConfigError`` for anything else."""
    m = POLICY_ID.match(policy_id)
    if not m:
        raise ConfigError(f"policy id {policy_id!r}: expected '<family>@<updates>', e.g. 'bc-cnn@600'")
    return m["family"], int(m["step"])


def is_learned_policy_id(spec: str) -> bool:
    return POLICY_ID.match(spec) is not None


def trained_policy_ids(root: Path) -> list[str]:
    """The policy ids saved under ``root``, by family then update count."""
    if not root.is_dir():
        return []
    ids = [d.name for d in root.iterdir() if d.is_dir() and POLICY_ID.match(d.name)
           and (d / f"{WEIGHTS}.json").is_file() and (d / f"{WEIGHTS}.safetensors").is_file()]
    return sorted(ids, key=lambda s: (parse_policy_id(s)[0], parse_policy_id(s)[1]))


class LearnedPolicy(Policy):
    """A trained image-based policy (``load_policy``)."""

    def __init__(self, policy_id: str, net, architecture: str, vocabulary: list[str], views: tuple[str, ...],
                 resolution: int, chunk: int, action_dim: int, threads: int = 0,
                 directory: Path | None = None) -> None:
        self.name = policy_id
        self.net = net.eval()
        self.architecture = architecture
        self.vocabulary = list(vocabulary)
        self._index = {s: i for i, s in enumerate(self.vocabulary)}
        self.views = tuple(views)
        self.resolution = int(resolution)
        self.chunk = int(chunk)
        self.action_dim = int(action_dim)
        self.threads = threads
        self.directory = directory
        self._features = None  # alexnet-mlp: the frozen trunk, built on first use

    def instruction_ids(self, instructions: list[str]) -> np.ndarray:
        unknown = sorted({s for s in instructions if s not in self._index})
        if unknown:
            raise ConfigError(f"policy {self.name}: unknown instruction(s) {unknown}; it was trained on "
                              f"{self.vocabulary}")
        return np.array([self._index[s] for s in instructions], dtype=np.int64)

    def act_batch(self, frames: dict[str, np.ndarray], instructions: list[str], states=None) -> np.ndarray:
        """Action chunks float32 ``(B, Δ, A)`` for uint8 frames ``{view: (B, H, W, 3)}`` (its ``views``); it sees
        no state (``states`` is ignored: it acts on images alone, imagined or real)."""
        import torch

        from harness.judges.classifier import torch_threads

        for v in self.views:
            if v not in frames:
                raise ConfigError(f"policy {self.name}: needs view {v!r}, got {sorted(frames)}")
            if frames[v].shape[1:] != (self.resolution, self.resolution, 3):
                raise ConfigError(f"policy {self.name}: view {v!r} frames are {frames[v].shape[1:]}, expected "
                                  f"{(self.resolution, self.resolution, 3)}")
        ids = torch.from_numpy(self.instruction_ids(instructions))
        n = len(ids)
        with torch.inference_mode(), torch_threads(self.threads):
            x = [torch.from_numpy(np.ascontiguousarray(frames[v])) for v in self.views]
            # One observation at a time, never as one batch: the CPU kernels block a batch differently from a
            # single frame, so a batched chunk differs in the last bits (measured: 1e-7) and a policy would act
            # differently in the closed loop (a batch of sessions) than in the simulator (one), which made the
            # oracle's imagined success differ from the real one. Batch-invariant, the oracle is exact.
            out = [self._forward([f[i:i + 1] for f in x], ids[i:i + 1]) for i in range(n)]
        return (torch.cat(out) if out else torch.zeros(0, self.chunk, self.action_dim)).numpy().astype(np.float32)

    def _forward(self, x: list, ids):
        import torch

        if self.architecture == "alexnet-mlp":
            if self._features is None:
                from harness.policies.networks import AlexNetFeatures

                self._features = AlexNetFeatures()
            return self.net.forward_features(torch.cat([self._features(f) for f in x], dim=1), ids)
        return self.net(x, ids)

    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        if not obs.images:
            raise ConfigError(f"policy {self.name}: an image-based policy needs Observation.images "
                              f"({', '.join(self.views)}); the caller rendered none")
        return self.act_batch({v: obs.images[v][None] for v in self.views}, [instruction])[0]


def build_network(architecture: str, cfg, n_views: int, n_instructions: int, chunk: int, action_dim: int):
    from harness.policies import networks

    if architecture == "bc-cnn":
        return networks.ChunkCNN(n_views, n_instructions, tuple(cfg.cnn_channels), cfg.embedding_dim, cfg.hidden,
                                 chunk, action_dim)
    if architecture == "alexnet-mlp":
        return networks.FrozenFeatureMLP(n_views, n_instructions, cfg.embedding_dim, cfg.hidden, chunk, action_dim)
    raise ConfigError(f"policy architecture {architecture!r}: expected one of {', '.join(ARCHITECTURES)}")


def load_policy(directory: str | Path) -> LearnedPolicy:
    """The policy saved in ``directory``; ``CheckpointError`` naming the file when something is missing."""
    from harness.checkpoints import load_checkpoint, read_meta
    from harness.config import PolicyConfig, config_from_table

    directory = Path(directory)
    meta = read_meta(directory, WEIGHTS)
    where = directory / f"{WEIGHTS}.json"
    for key in ("policy_id", "architecture", "vocabulary", "views", "resolution", "chunk", "action_dim", "config"):
        if key not in meta:
            raise CheckpointError(f"{where}: missing key {key!r}; not a policy checkpoint")
    try:
        cfg = config_from_table(PolicyConfig, dict(meta["config"]), str(where))
    except ConfigError as e:
        raise CheckpointError(f"{where}: the recorded [policies] config does not read ({e})") from None
    net = build_network(meta["architecture"], cfg, len(meta["views"]), len(meta["vocabulary"]), meta["chunk"],
                        meta["action_dim"])
    load_checkpoint(directory, WEIGHTS, net)
    if meta["architecture"] == "alexnet-mlp":
        import metrics

        now = metrics.lpips_net().name
        if meta.get("feature_backbone") != now:
            raise CheckpointError(f"{where}: trained on {meta.get('feature_backbone')} features, but this machine's "
                                  f"LPIPS trunk is {now}; run `harness lpips` to fetch the pretrained trunk, or "
                                  "retrain the policies")
    return LearnedPolicy(meta["policy_id"], net, meta["architecture"], meta["vocabulary"], tuple(meta["views"]),
                         meta["resolution"], meta["chunk"], meta["action_dim"], cfg.threads, directory)


def read_policy_meta(directory: Path) -> dict:
    """A saved policy's ``policy.json`` (``CheckpointError`` naming the file when it is missing or unreadable)."""
    from harness.checkpoints import read_meta

    return read_meta(Path(directory), WEIGHTS)
