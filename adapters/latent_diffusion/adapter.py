"""``LatentVideoAdapter``: the ``WorldModel`` behind which each latent video-diffusion baseline runs.

A subclass sets ``name``, ``config_class`` (its ``LatentVideoConfig`` with its own defaults) and ``design`` (its
``Design``); everything else is shared. A session keeps, per imagined rollout, the latents of every frame so
far (o_0 encoded by the VAE, then the model's own predictions, never re-encoded from decoded pixels) and the
chunk that led into each; ``step`` assembles the history frames at t − kΔ (o_0 before the start; o_t itself
in the "w/o memory" variant, as in the windows trained with history dropout), samples the next latent frame
and decodes every view. A change-predicting model (``predict = "change"``) samples the latent change instead:
the next latent is z_t plus it, and the frames are the last output frames plus the decoded change
D(z_{t+Δ}) − D(z_t) where it reaches 3 grey levels (dilated by 2 pixels), copied exactly elsewhere. A
pose-conditioned design (Ctrl-World) also keeps each frame's robot pose: o_0's from ``RolloutStart.proprio``, every
imagined frame's advanced from the last by the model's fitted pose step and the chunk that led into it.

The model trains and imagines on ``ctx.device``: a session's latents stay there, its actions go over once a step
and its frames come back decoded (``next_latents`` is the sampling step alone, on device tensors).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from adapters.latent_diffusion.config import Design, LatentVideoConfig
from harness.world_model import NO_MEMORY, Capabilities, LoadContext, Prediction, RolloutStart, WorldModel


class LatentVideoAdapter(WorldModel, abstract=True):
    trainable = True
    config_class: ClassVar[type] = LatentVideoConfig
    design: ClassVar[Design]

    def __init__(self, model, use_memory: bool = True, seed: int = 0, recipe: str = "") -> None:
        self.model, self.use_memory, self.seed, self.recipe = model, use_memory, seed, recipe
        self.variant = None if use_memory else NO_MEMORY
        self._s = None

    # ---- training / loading ----------------------------------------------------------------------------
    @classmethod
    def train(cls, ctx: LoadContext, resume: bool = True, show_progress: bool = True) -> dict:
        from adapters.latent_diffusion.train import train

        return train(cls.name, ctx.profile.model_config(cls.name), cls.design, ctx.dataset_dir, ctx.checkpoint_dir,
                     ctx.profile.name, resume=resume, show_progress=show_progress,
                     log=lambda m: print(f"harness: {m}", flush=True), device=ctx.device)

    @classmethod
    def plan_stages(cls, profile, data) -> list:
        from adapters.latent_diffusion.plan import plan_stages

        return plan_stages(cls.name, profile, data)

    @classmethod
    def load(cls, ctx: LoadContext) -> "LatentVideoAdapter":
        from adapters.latent_diffusion.model import LatentVideoModel

        return cls(LatentVideoModel.load(ctx.checkpoint_dir, cls.config_class, cls.design, device=ctx.device),
                   recipe=ctx.profile.name)

    def reference_models(self) -> list[WorldModel]:
        """The vae-oracle rows: what the shared VAE alone costs, decoded as frames and as changes
        (``reference.py``; the runner keeps one of each for the baselines that share the VAE)."""
        from adapters.latent_diffusion.reference import VaeOracleAdapter

        if not self.use_memory:
            return []
        m = self.model
        return [VaeOracleAdapter(m.vae, m.resolution), VaeOracleAdapter(m.vae, m.resolution, residual=True)]

    def without_memory(self) -> "LatentVideoAdapter":
        if not self.model.cfg.history_offsets:
            return super().without_memory()
        return type(self)(self.model, use_memory=False, seed=self.seed, recipe=self.recipe)

    def levers(self) -> dict:
        """Settings outside the original's recipe: change prediction (``predict = "change"``)."""
        return {"predict": self.model.cfg.predict} if self.model.cfg.predict != "frame" else {}

    @property
    def display_name(self) -> str:
        name = self.name if not self.levers() else f"{self.name} ({self.recipe or 'own'} recipe: change prediction)"
        return name if self.use_memory else f"{name} (w/o memory)"

    def capabilities(self) -> Capabilities:
        cfg, has_memory = self.model.cfg, bool(self.model.cfg.history_offsets)
        return Capabilities(views=self.model.views, progress=False, memory=self.use_memory and has_memory,
                            no_memory_variant=self.use_memory and has_memory, language=self.design.language,
                            chunk_lengths=(cfg.chunk_min, cfg.chunk_max), resolutions=(self.model.resolution,),
                            pretrained=False)

    # ---- sessions --------------------------------------------------------------------------------------
    def start(self, batch: RolloutStart) -> None:
        import torch

        from harness.compute import device_generator

        m = self.model
        poses = None
        if m.pose_model is not None:  # the robot's pose in o_0, from the state it reports
            if batch.proprio is None or len(batch.proprio) != batch.batch_size:
                raise ValueError(f"{self.name}: conditions every frame on the robot's pose, so each session needs "
                                 f"RolloutStart.proprio (B={batch.batch_size}, P), got "
                                 f"{None if batch.proprio is None else np.shape(batch.proprio)}")
            poses = {0: m.pose_model.pose_of(batch.proprio)}
        z0 = m.encode_frames({v: batch.frames[v] for v in m.views})
        self._s = {"poses": poses, "ids": list(batch.session_ids), "t": 0, "latents": {0: z0}, "incoming": {0: None},
                   # predict "change": the last output frames and the decoding of their latents, which the next
                   # decoded change is measured from and written onto
                   "frames": {v: np.array(batch.frames[v], copy=True) for v in m.views},
                   "decoded": m.decode_frames(z0) if m.cfg.predict == "change" else None,
                   "text": torch.from_numpy(np.stack([m.encode_text(s) for s in batch.instructions])).to(m.device),
                   "gen": device_generator(m.device, self.seed)}  # sampling draws where the model is

    def next_latents(self, actions: np.ndarray):
        """The sampling step of ``step``: the target latents (b, V, c, h, w) after the session so far and
        ``actions`` (b, Δ, A), on the model's device (before a change-predicting model adds z_t); the session
        itself is left as it is."""
        import torch

        m, s = self.model, self._s
        b, d = actions.shape[0], actions.shape[1]
        t, dev = s["t"], m.device
        if self.use_memory:
            idx = [t - k * d for k in sorted(m.cfg.history_offsets, reverse=True)]
            real = [i >= 0 for i in idx]
            idx = [max(i, 0) for i in idx]
        else:
            idx, real = [t] * len(m.cfg.history_offsets), [False] * len(m.cfg.history_offsets)
        idx, real = idx + [t], real + [True]
        context = torch.stack([s["latents"][i] for i in idx], dim=1)
        zeros = np.zeros_like(actions)
        chunks, has = [], []
        for i, r in zip(idx, real):
            known = r and s["incoming"].get(i) is not None and m.design.diffusion_forcing
            chunks.append(s["incoming"][i] if known else zeros)
            has.append(known)
        target, mask = m.action_array(list(actions))
        arr = np.stack([m.action_array(list(c))[0] for c in chunks] + [target], axis=1)  # (b, f, k, a)
        pose = None
        if m.pose_model is not None:  # each context frame's pose, then the pose this chunk leads to
            pm = m.pose_model
            raw = [s["poses"][i] for i in idx] + [pm.advance(s["poses"][t], actions)]
            pose = torch.from_numpy(np.stack([pm.normalise(p) for p in raw], axis=1)).to(dev)
        return m.sample_next(context, torch.tensor(has, device=dev).expand(b, -1), torch.from_numpy(arr).to(dev),
                             torch.from_numpy(mask).to(dev), s["text"], s["gen"], pose=pose)

    def step(self, actions: np.ndarray) -> Prediction:
        m, s = self.model, self._s
        d, t = actions.shape[1], s["t"]
        z = self.next_latents(actions)
        frames = None
        if m.cfg.predict == "change":  # the sample is the latent change: add it, decode the change onto the frames
            z = s["latents"][t] + z / m.change_scale
            frames, s["decoded"] = m.decode_changes(z, s["decoded"], s["frames"])
        s["t"] = t + d
        s["latents"][s["t"]] = z
        s["incoming"][s["t"]] = np.asarray(actions, dtype=np.float32)
        if s["poses"] is not None:
            s["poses"][s["t"]] = m.pose_model.advance(s["poses"][t], actions)
        # keep o_0 (the stand-in before the start) and the frames a later step can still reach
        oldest = s["t"] - max(m.cfg.history_offsets, default=0) * d
        for i in [i for i in s["latents"] if 0 < i < oldest]:
            del s["latents"][i], s["incoming"][i]
            if s["poses"] is not None:
                del s["poses"][i]
        frames = frames if frames is not None else m.decode_frames(z)
        s["frames"] = frames
        return Prediction(session_ids=list(s["ids"]), frames=frames)

    def end(self) -> None:
        self._s = None
