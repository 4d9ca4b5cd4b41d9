"""``DWorldEvalAdapter``: the trained dWorldEval behind the harness's ``WorldModel`` interface.

A session holds, per imagined rollout, the codes of its current frame (every view; its own last prediction
after the first step; with change tokens also the frames themselves, which the next tokens change), its keyframe memory (the most recent K frames at stride Δ, history view only, at
reduced resolution, with their absolute frame indices: Sec. 3.2.2) and the instruction's text ids. ``step``
builds the unified sequences of the batch, decodes future views and progress jointly with 16-step parallel
decoding (Sec. 3.3) and detokenises the frames. ``without_memory()`` is the same weights with K = 0 (Table 2).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from adapters.dworldeval.config import DWorldEvalConfig, lever_labels
from harness.world_model import NO_MEMORY, Capabilities, LoadContext, Prediction, RolloutStart, WorldModel

if TYPE_CHECKING:
    from adapters.dworldeval.model import DWorldEvalModel

# torch and the model's modules are imported where a model is built or run: a profile's [models.dworldeval]
# table is checked against DWorldEvalConfig whenever a profile is read, which must stay cheap


class DWorldEvalAdapter(WorldModel):
    name = "dworldeval"
    trainable = True
    config_class = DWorldEvalConfig

    def __init__(self, model: DWorldEvalModel, use_memory: bool = True, seed: int = 0, recipe: str = "") -> None:
        self.model, self.use_memory, self.seed, self.recipe = model, use_memory, seed, recipe
        self.variant = None if use_memory else NO_MEMORY
        self._s = None

    # ---- training / loading ----------------------------------------------------------------------------
    @classmethod
    def train(cls, ctx: LoadContext, resume: bool = True, show_progress: bool = True) -> dict:
        from adapters.dworldeval.train import train
        from harness.data.reader import DatasetReader
        from harness.envs import env_backend_class

        env = DatasetReader(ctx.dataset_dir, verify=False).config["env"]
        history_view = env_backend_class(env).third_person_view or ctx.views[0]
        return train(ctx.profile.model_config(cls.name), ctx.dataset_dir, ctx.checkpoint_dir, history_view,
                     resume=resume, show_progress=show_progress,
                     log=lambda m: print(f"harness: {m}", flush=True), eval_chunk=ctx.profile.eval.chunk,
                     device=ctx.device)

    @classmethod
    def plan_stages(cls, profile, data) -> list:
        from adapters.dworldeval.plan import plan_stages

        return plan_stages(profile, data)

    @classmethod
    def load(cls, ctx: LoadContext) -> "DWorldEvalAdapter":
        from adapters.dworldeval.model import DWorldEvalModel

        return cls(DWorldEvalModel.load(ctx.checkpoint_dir, device=ctx.device), recipe=ctx.profile.name)

    def reference_models(self) -> list[WorldModel]:
        """The tokenized-oracle rows: what this checkpoint's tokens alone cost (``reference.py``). Image-code
        targets: the codes decoded as frames and as changes; change tokens: the change tokenizer's row."""
        from adapters.dworldeval.reference import ChangeTokenizedOracleAdapter, TokenizedOracleAdapter

        if not self.use_memory:
            return []
        if self.model.change is not None:
            return [ChangeTokenizedOracleAdapter(self.model.change, self.model.resolution)]
        return [TokenizedOracleAdapter(self.model), TokenizedOracleAdapter(self.model, residual=True)]

    def without_memory(self) -> "DWorldEvalAdapter":
        return DWorldEvalAdapter(self.model, use_memory=False, seed=self.seed, recipe=self.recipe)

    def levers(self) -> dict:
        """The checkpoint's settings outside the paper's recipe (``config.lever_labels``), with their values."""
        cfg = self.model.cfg.to_json()
        return {k: cfg[k] for k in lever_labels(self.model.cfg)}

    @property
    def display_name(self) -> str:
        """``dworldeval``, or with levers ``dworldeval (quick recipe: change tokens, action broadcast, …)``."""
        labels = list(dict.fromkeys(lever_labels(self.model.cfg).values()))
        name = self.name if not labels else f"{self.name} ({self.recipe or 'own'} recipe: {', '.join(labels)})"
        return name if self.use_memory else f"{name} (w/o memory)"

    def capabilities(self) -> Capabilities:
        cfg = self.model.cfg
        return Capabilities(views=self.model.views, progress=True, memory=self.use_memory and cfg.history_frames > 0,
                            no_memory_variant=self.use_memory and cfg.history_frames > 0, language=True,
                            chunk_lengths=(cfg.chunk_min, min(cfg.chunk_max, 9)),
                            resolutions=(self.model.resolution,), pretrained=False)

    # ---- sessions --------------------------------------------------------------------------------------
    def start(self, batch: RolloutStart) -> None:
        from adapters.dworldeval.image_tokenizer import downsample_frames
        from harness.compute import device_generator

        m = self.model
        b = batch.batch_size
        current = np.stack([m.encode_frames(batch.frames[v]) for v in m.views], axis=1)  # (b, v, h*w)
        hist0 = m.encode_frames(downsample_frames(batch.frames[m.history_view], m.cfg.history_resolution))
        self._s = {
            "ids": list(batch.session_ids), "chunk": batch.chunk, "t": 0,
            "text": [m.encode_instruction(s) for s in batch.instructions],
            "current": current,
            # with change tokens: the frames the next step's tokens change (o_0, then the model's own last frames)
            "frames": {v: np.array(batch.frames[v], copy=True) for v in m.views} if m.change is not None else None,
            # memory: (frame index, history codes) of every frame so far; the window picks t - kΔ from it
            "memory": [{0: hist0[i]} for i in range(b)],
            "gen": device_generator(m.device, self.seed),  # sampling draws where the model is
        }

    def step(self, actions: np.ndarray) -> Prediction:
        from adapters.dworldeval.diffusion import decode
        from adapters.dworldeval.image_tokenizer import downsample_frames
        from adapters.dworldeval.text_tokenizer import token_to_progress

        m, s = self.model, self._s
        b, d = actions.shape[0], actions.shape[1]
        K = m.cfg.history_frames
        t = s["t"]
        idx = np.array([t - k * d for k in range(K, 0, -1)], dtype=np.int64)
        idx = np.where(idx >= 0, idx, -1)
        hidx = np.tile(idx, (b, 1)) if self.use_memory else np.full((b, K), -1, dtype=np.int64)
        hcodes = None
        if K:
            nh = next(iter(s["memory"][0].values())).shape[0]
            hcodes = np.zeros((b, K, nh), dtype=np.int64)
            for i in range(b):
                for k, j in enumerate(hidx[i]):
                    if j >= 0:
                        hcodes[i, k] = s["memory"][i][int(j)]
        tokens = m.sequences(s["text"], np.full(b, d), hidx, hcodes, s["current"], m.action_tokens(list(actions)))
        codes, prog, _ = decode(m.net, tokens, m.cfg.decode_steps, m.cfg.decode_temperature, s["gen"],
                                guidance_scale=m.cfg.guidance_scale)
        codes = codes.numpy().reshape(b, len(m.views), -1)
        if m.change is None:
            frames = {v: m.decode_frames(codes[:, i], m.resolution) for i, v in enumerate(m.views)}
            s["current"] = codes
        else:  # change tokens act on the last frames; the next step reads the new frames' image codes
            frames = {v: m.decode_targets(codes[:, i], s["frames"][v]) for i, v in enumerate(m.views)}
            s["frames"] = frames
            s["current"] = np.stack([m.encode_frames(frames[v]) for v in m.views], axis=1)
        s["t"] = t + d
        hist = m.encode_frames(downsample_frames(frames[m.history_view], m.cfg.history_resolution))
        for i in range(b):
            s["memory"][i][s["t"]] = hist[i]
        progress = np.array([token_to_progress(int(p)) for p in prog], dtype=np.float64)
        return Prediction(session_ids=list(s["ids"]), frames=frames, progress=progress)

    def end(self) -> None:
        self._s = None
