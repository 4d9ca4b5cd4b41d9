"""``harness plan --profile NAME``: what each training stage of a profile needs, estimated from the code.

For every trainable network of the profile the plan builds it at the profile's shapes on PyTorch's ``meta``
device (shapes only, no memory), runs one training step's forward and backward there at the profile's batch
size, and counts:

- **parameters**, and the training state they imply in fp32 with AdamW: weights, gradients and the two moments,
  16 bytes a parameter;
- **activations**: the bytes of every tensor autograd saves for the backward pass (``saved_tensors_hooks``,
  each storage once, parameters excluded), i.e. what a GPU holds between forward and backward at that batch.
  It is measured in the step's own dtypes (fp32 here; bf16 autocast roughly halves it where it applies);
- **host memory** of the data the stage keeps (the frame cache, capped at ``FRAME_CACHE_MAX_BYTES``; the
  token or latent cache of every frame), from the dataset's size at the profile's horizon;
- the stage's **wall-clock cap** from the profile (the seconds that bind on a slow machine; on a fast one the
  step counts end a stage earlier).

The GPU peak of a stage is about training state + activations (plus the framework's workspace, a few GB); a
stage over a card's memory needs a smaller batch, gradient accumulation or activation checkpointing. The
numbers are estimates from shapes, not measurements on a GPU.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import torch

from harness.config import Profile

GB = 1e9
ADAMW_BYTES_PER_PARAM = 16  # fp32 weight + gradient + two moments


@dataclass(frozen=True)
class PlanData:
    """What a model's stages need to know of the profile's dataset."""

    frames_per_view: int  # frames of each view in all splits, at the profile's horizon
    frame_cache_bytes: int  # what a trainer holds of them (capped at FRAME_CACHE_MAX_BYTES)


@dataclass
class StagePlan:
    stage: str
    params: int
    train_state_gb: float
    batch: int
    activations_gb: float
    host_gb: float
    seconds_cap: float
    note: str = ""

    @property
    def gpu_gb(self) -> float:
        return self.train_state_gb + self.activations_gb

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "gpu_gb": round(self.gpu_gb, 2)}


def saved_activation_bytes(step, params) -> int:
    """Bytes of the tensors autograd saves while ``step()`` runs its forward (each storage once; ``params``'
    storages excluded). On meta tensors nothing is allocated."""
    skip = {p.untyped_storage()._cdata for p in params}
    seen: dict[int, int] = {}

    def pack(t):
        key = t.untyped_storage()._cdata
        if key not in skip:
            seen[key] = max(seen.get(key, 0), t.untyped_storage().nbytes())
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        step()
    return sum(seen.values())


def _frames_per_view(profile: Profile) -> int:
    """Frames per view of the profile's dataset at its horizon (the platform's task horizons when ``max_steps``
    is 0), all splits."""
    from harness.envs import make_env

    data = profile.data
    with make_env(data.env) as env:
        horizons = [data.max_steps or env.task_spec(t).max_steps for t in env.expand_task_names(data.tasks)]
    return int(sum(h + 1 for h in horizons) * data.episodes_per_task)


def plan(profile: Profile) -> list[StagePlan]:
    from harness.data.reader import FRAME_CACHE_MAX_BYTES

    data = profile.data
    n_views, res = len(data.views), data.resolution
    frames = _frames_per_view(profile)
    frame_bytes = frames * n_views * res * res * 3
    frame_cache = min(frame_bytes, FRAME_CACHE_MAX_BYTES)
    out = []

    # every registered model plans its own stages (``WorldModel.plan_stages``); a stage two models share (the
    # baselines' VAE) is counted once
    from harness.models import ADAPTERS

    data_info = PlanData(frames_per_view=frames, frame_cache_bytes=frame_cache)
    seen = set()
    for name in ADAPTERS.names():
        for stage in ADAPTERS.get(name).plan_stages(profile, data_info):
            if stage.stage not in seen:
                seen.add(stage.stage)
                out.append(stage)

    # the success judge and the policy family
    from harness.judges.classifier import build_network

    jcfg = profile.judge
    with torch.device("meta"):
        judge = build_network(jcfg, 10)
    f = torch.zeros(jcfg.batch_size, res, res, 3, dtype=torch.uint8, device="meta")
    ids = torch.zeros(jcfg.batch_size, dtype=torch.long, device="meta")
    act = saved_activation_bytes(lambda: judge(f, ids).sum().backward(), list(judge.parameters()))
    n = sum(p.numel() for p in judge.parameters())
    out.append(StagePlan("success judge", n, n * ADAMW_BYTES_PER_PARAM / GB, jcfg.batch_size, act / GB,
                         min(frames * res * res * 3, FRAME_CACHE_MAX_BYTES) / GB, jcfg.seconds, "frame cache (one view)"))
    from harness.policies.training import families

    fams = families(profile.policies)
    out.append(StagePlan(f"policies: {len(fams)} training runs", 0, 0.0, profile.policies.batch_size, float("nan"),
                         float("nan"), len(fams) * profile.policies.seconds,
                         "small CNNs / MLPs; each run capped at [policies] seconds"))
    return out


def render(profile: Profile, stages: list[StagePlan]) -> str:
    def gb(v: float) -> str:
        return "—" if v != v else f"{v:.2f}"

    lines = [f"# Resource plan: profile {profile.name} ({profile.data.env}, {profile.data.resolution}², "
             f"{len(profile.data.views)} views, {profile.data.episodes_per_task} episodes a task)", "",
             "| stage | parameters | training state GB (fp32 AdamW) | batch | activations GB | GPU GB (state + "
             "activations) | host GB (its data) | wall-clock cap h | note |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for s in stages:
        lines.append(f"| {s.stage} | {s.params / 1e6:.1f}M | {gb(s.train_state_gb)} | {s.batch} | "
                     f"{gb(s.activations_gb)} | {gb(s.gpu_gb)} | {gb(s.host_gb)} | {s.seconds_cap / 3600:.1f} | "
                     f"{s.note} |")
    total = sum(s.seconds_cap for s in stages)
    lines += ["", f"Wall-clock caps together: {total / 3600:.1f} h ({total / 86400:.1f} days) of training, one stage "
                  "after another on one device; the step counts end a stage earlier on a fast GPU. Estimated "
                  "from the code on the meta device (harness/plan.py), not measured on a GPU."]
    return "\n".join(lines) + "\n"


def to_json(profile: Profile, stages: list[StagePlan]) -> str:
    return json.dumps({"profile": profile.name, "stages": [s.to_json() for s in stages],
                       "wall_clock_cap_hours": round(sum(s.seconds_cap for s in stages) / 3600, 2)}, indent=1)
