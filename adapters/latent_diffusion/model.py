"""``LatentVideoModel``: one trained baseline — the shared VAE, the transformer and conditioner, the action
normalisation and the instruction vocabulary — with the one denoising call that training and sampling share.

A checkpoint directory holds (safetensors + JSON only):
    model.json              config, design, views, resolution, action statistics, vocabulary (and, for a
                            pose-conditioned design, the pose model: ``PoseModel``)
    denoiser.{safetensors,json,optim.safetensors}   transformer + conditioner (and its AdamW state)
    vae/                    the VAE (``shared_vae.py``)

The model runs on one device (``to``, ``load(..., device=...)``): the denoiser and the VAE there, every tensor of
a denoising call there too, the noise drawn there with the caller's generator for it
(``harness.compute.device_generator``). The weights are initialised on the CPU whatever the device, so a model
starts from the same weights everywhere.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from adapters.latent_diffusion.conditioning import Conditioner
from adapters.latent_diffusion.config import Design, LatentVideoConfig
from adapters.latent_diffusion.dit import LatentVideoDiT
from adapters.latent_diffusion.objectives import make_objective
from adapters.latent_diffusion.shared_vae import VAE_DIR
from adapters.latent_diffusion.vae import ConvVAE
from harness.checkpoints import exists, load_checkpoint
from harness.compute import autocast
from harness.config import config_from_table
from harness.errors import CheckpointError

MODEL_JSON = "model.json"
DENOISER = "denoiser"
DENOISER_EMA = "denoiser_ema"  # the weight EMA (``ema_decay`` > 0): what sampling loads"
FORMAT = 1
DESIGN_LATER_KEYS = {"pose": False}
_WORD = re.compile(r"[^\W_]+")


def words(text: str) -> list[str]:
    return _WORD.findall(text.lower())


class PoseModel:
    """The robot's pose in every frame a pose-conditioned model (Ctrl-World) sees.

    Ctrl-World's actions are end-effector poses, so an imagined frame's pose is the action that led into it. A
    harness dataset's actions are the platform's own (Meta-World's: hand displacements and the gripper), so the
    pose of an imagined frame is the last pose advanced by a linear step fitted by least squares on the training
    episodes: pose_{t+Δ} − pose_t ≈ [Σ_k a_{t+k}, Δ, 1] · W. Recorded frames (o_0, and every frame of a training
    window's context) have their recorded pose: the robot's own columns of the dataset's proprio
    (``EnvBackend.robot_state_columns``). The network reads poses normalised by the training mean and std.
    """

    def __init__(self, columns, mean, std, step, fit_r2=None) -> None:
        self.columns = tuple(int(c) for c in columns)
        self.mean = np.asarray(mean, np.float64)
        self.std = np.maximum(np.asarray(std, np.float64), 1e-6)
        self.step = np.asarray(step, np.float64)  # (A + 2, pose dims)
        self.fit_r2 = None if fit_r2 is None else [float(r) for r in fit_r2]
        if self.step.shape[1:] != (len(self.columns),) or self.mean.shape != (len(self.columns),):
            raise ValueError(f"pose model: step {self.step.shape} / mean {self.mean.shape} do not match "
                             f"{len(self.columns)} pose columns")

    @property
    def dim(self) -> int:
        return len(self.columns)

    def pose_of(self, proprio: np.ndarray) -> np.ndarray:
        """The robot's pose (..., dims) in recorded state vectors (..., P)."""
        proprio = np.asarray(proprio, np.float64)
        if proprio.shape[-1] <= max(self.columns):
            raise ValueError(f"pose model: a state vector of {proprio.shape[-1]} values, expected more than "
                             f"{max(self.columns)} (the pose columns {list(self.columns)})")
        return proprio[..., list(self.columns)]

    def advance(self, pose: np.ndarray, chunks: np.ndarray) -> np.ndarray:
        """Poses (b, dims) after chunks (b, Δ, A) of actions."""
        chunks = np.asarray(chunks, np.float64)
        x = np.concatenate([chunks.sum(1), np.full((len(chunks), 1), chunks.shape[1]), np.ones((len(chunks), 1))], 1)
        return np.asarray(pose, np.float64) + x @ self.step

    def normalise(self, pose: np.ndarray) -> np.ndarray:
        return ((np.asarray(pose, np.float64) - self.mean) / self.std).astype(np.float32)

    @classmethod
    def fit(cls, episodes, columns, chunk_min: int, chunk_max: int) -> "PoseModel":
        """Least squares over every (t, Δ) of ``episodes`` (each with ``proprio`` (T+1, P), ``actions`` (T, A))."""
        xs, ys, poses = [], [], []
        for ep in episodes:
            p = np.asarray(ep.proprio, np.float64)[:, list(columns)]
            a = np.asarray(ep.actions, np.float64)
            poses.append(p)
            csum = np.concatenate([np.zeros((1, a.shape[1])), np.cumsum(a, 0)])
            for d in range(chunk_min, chunk_max + 1):
                n = len(a) - d + 1
                if n <= 0:
                    continue
                xs.append(np.concatenate([csum[d:d + n] - csum[:n], np.full((n, 1), d), np.ones((n, 1))], 1))
                ys.append(p[d:d + n] - p[:n])
        if not xs:
            raise ValueError("pose model: no training window long enough to fit the pose step")
        x, y = np.concatenate(xs), np.concatenate(ys)
        step = np.linalg.lstsq(x, y, rcond=None)[0]
        res, tot = ((y - x @ step) ** 2).sum(0), ((y - y.mean(0)) ** 2).sum(0)
        allp = np.concatenate(poses)
        return cls(columns, allp.mean(0), allp.std(0), step, fit_r2=1.0 - res / np.maximum(tot, 1e-12))

    def to_json(self) -> dict:
        return {"columns": list(self.columns), "mean": self.mean.tolist(), "std": self.std.tolist(),
                "step": self.step.tolist(), "fit_r2": self.fit_r2}

    @classmethod
    def from_json(cls, doc: dict) -> "PoseModel":
        return cls(doc["columns"], doc["mean"], doc["std"], doc["step"], doc.get("fit_r2"))


def _frames(t: torch.Tensor | None, start: int, stop: int | None) -> torch.Tensor | None:
    """Frames ``start:stop`` of a per-frame tensor (b, f, ...), or None."""
    return None if t is None else t[:, start:stop]


class Denoiser(nn.Module):
    def __init__(self, dit: LatentVideoDiT, cond: Conditioner) -> None:
        super().__init__()
        self.dit, self.cond = dit, cond

    def forward(self, z, net_level, actions, steps_mask, has_action, text, pose=None):
        cond, ctx, pad = self.cond(net_level, actions, steps_mask, has_action, text, pose)
        return self.dit(z, cond, ctx, pad)


class LatentVideoModel:
    def __init__(self, name: str, cfg: LatentVideoConfig, design: Design, views, resolution: int, vae: ConvVAE,
                 vocabulary: list[str], action_mean: np.ndarray, action_std: np.ndarray,
                 pose_model: PoseModel | None = None) -> None:
        self.name, self.cfg, self.design = name, cfg, design
        if design.pose and pose_model is None:
            raise ValueError(f"{name}: a pose-conditioned design needs its pose model (fitted by training)")
        if (cfg.current_noise_max or cfg.history_noise_std) and design.objective != "edm":
            from harness.errors import ConfigError

            raise ConfigError(f"{name}: current_noise_max/history_noise_std are EDM σ; this design's objective is "
                              f"{design.objective!r} (set both to 0)")
        self.pose_model = pose_model if design.pose else None
        self.views, self.resolution, self.vae = tuple(views), int(resolution), vae
        self.vocabulary = list(vocabulary)
        self.word_ids = {w: i + 2 for i, w in enumerate(self.vocabulary)}  # 0 padding, 1 unknown
        self.action_mean = np.asarray(action_mean, dtype=np.float32)
        self.action_std = np.maximum(np.asarray(action_std, dtype=np.float32), 1e-3)
        self.objective = make_objective(design.objective)
        # predict "change": 1 / std of the training latent changes, measured by training (None until then)
        self.change_scale: float | None = None
        self.latent_shape = vae.latent_shape(self.resolution)
        with torch.random.fork_rng(devices=[]):  # the init follows cfg.seed alone
            torch.manual_seed(cfg.seed)
            dit = LatentVideoDiT(self.latent_shape, len(self.views), cfg.frames, cfg.patch, cfg.d_model, cfg.layers,
                                 cfg.heads, cfg.mlp_ratio, cross_attention=design.action_route != "adaln",
                                 canvas=design.canvas)
            cond = Conditioner(design.action_route, cfg.d_model, len(self.action_mean), cfg.chunk_max,
                               len(self.vocabulary) + 2, cfg.max_text_tokens, design.language,
                               pose_dim=self.pose_model.dim if self.pose_model else 0)
            self.net = Denoiser(dit, cond)
        dit.checkpoint_blocks = cfg.activation_checkpointing

    @property
    def action_dim(self) -> int:
        return len(self.action_mean)

    @property
    def device(self) -> torch.device:
        return next(self.net.parameters()).device

    def to(self, device: str | torch.device) -> "LatentVideoModel":
        """The denoiser and the VAE on ``device`` (in place; the VAE may be shared with other models)."""
        self.net.to(device)
        self.vae.to(device)
        return self

    def parameter_count(self) -> dict:
        return {"denoiser": sum(p.numel() for p in self.net.parameters()),
                "vae": sum(p.numel() for p in self.vae.parameters())}

    # ---- inputs ----------------------------------------------------------------------------------------
    def encode_text(self, instruction: str) -> np.ndarray:
        ids = [self.word_ids.get(w, 1) for w in words(instruction)][: self.cfg.max_text_tokens]
        return np.array(ids + [0] * (self.cfg.max_text_tokens - len(ids)), dtype=np.int64)

    def action_array(self, chunks) -> tuple[np.ndarray, np.ndarray]:
        """Chunks (each (Δ, A)) -> normalised float32 (b, chunk_max, A) zero-padded and the steps mask (b, chunk_max)."""
        k, a = self.cfg.chunk_max, self.action_dim
        out, mask = np.zeros((len(chunks), k, a), np.float32), np.zeros((len(chunks), k), bool)
        for i, c in enumerate(chunks):
            c = np.asarray(c, dtype=np.float32)
            if c.ndim != 2 or c.shape[1] != a or not 1 <= len(c) <= k:
                raise ValueError(f"{self.name}: an action chunk must be (Δ, {a}) with Δ in 1..{k}, got {c.shape}")
            out[i, : len(c)] = (c - self.action_mean) / self.action_std
            mask[i, : len(c)] = True
        return out, mask

    def encode_frames(self, frames: dict[str, np.ndarray]) -> torch.Tensor:
        """{view: uint8 (b, H, W, 3)} -> scaled latents (b, V, c, h, w)."""
        return torch.stack([self.vae.encode(frames[v]) for v in self.views], dim=1)

    def decode_frames(self, latents: torch.Tensor) -> dict[str, np.ndarray]:
        return {v: self.vae.decode(latents[:, i]) for i, v in enumerate(self.views)}

    def decode_changes(self, latents: torch.Tensor, decoded_before: dict, frames_before: dict) -> tuple[dict, dict]:
        """(frames, their latents' decoding): ``frames_before`` {view: uint8 (b, H, W, 3)} plus the decoded change
        from ``decoded_before`` (the decoding of the previous latents) to the decoding of ``latents`` (b, V, c,
        h, w), where it reaches CHANGE_THRESHOLD grey levels, dilated by GATE_MARGIN_PX; exactly
        ``frames_before`` elsewhere (``vae-oracle[residual]`` applies the same rule to the true frames)."""
        from adapters import change_coding
        from adapters.latent_diffusion.reference import GATE_MARGIN_PX

        decoded = self.decode_frames(latents)
        out = {}
        for v in self.views:
            change = change_coding.decoded_change(decoded[v], decoded_before[v])
            gate = change_coding.pixel_gate(change, change_coding.CHANGE_THRESHOLD, GATE_MARGIN_PX)
            out[v] = change_coding.composite(frames_before[v], change, gate)
        return out, decoded

    # ---- the denoising call ----------------------------------------------------------------------------
    def predict(self, z, level, actions, steps_mask, has_action, text, pose=None):
        """The network's output for noisy latents ``z`` (b, f, V, c, h, w) at ``level`` (b, f) (``pose`` (b, f, p)
        normalised, for a pose-conditioned design)."""
        obj = self.objective
        with autocast(self.cfg.precision, z.device.type):  # bf16 matmuls where asked; the prediction in fp32
            return self.net(obj.net_input(z, level), obj.net_level(level), actions, steps_mask, has_action,
                            text, pose).float()

    @torch.no_grad()
    def sample_next(self, context: torch.Tensor, context_has_action: torch.Tensor, actions: torch.Tensor,
                    steps_mask: torch.Tensor, text: torch.Tensor | None, gen: torch.Generator,
                    steps: int | None = None, guidance_scale: float | None = None,
                    pose: torch.Tensor | None = None) -> torch.Tensor:
        """The target frame's latents (b, V, c, h, w) after ``context`` (b, f−1, V, c, h, w) of history and o_t.

        ``actions`` (b, f, k, a): per frame, the chunk that led into it (the last: the chunk to imagine);
        context frames are re-noised to ``cfg.context_noise`` (fresh noise, fixed through the sampling; with
        ``context_noise_mode`` "label" they stay clean and only their level label says ``context_noise``); with
        guidance, the unconditional pass drops the target's chunk (the null embedding), as action dropout did
        in training (the poses stay: they are the frames', not the chunk's). ``pose`` (b, f, p): each frame's
        normalised pose (pose-conditioned designs). Every input on the model's device, ``gen`` a generator for
        it; the result stays there.
        """
        obj, cfg = self.objective, self.cfg
        steps = steps or cfg.sampling_steps
        scale = cfg.guidance_scale if guidance_scale is None else guidance_scale
        b, fc = context.shape[:2]
        dev = context.device
        ctx_level = torch.full((b, fc), float(cfg.context_noise if cfg.context_noise else obj.clean_level), device=dev)
        if cfg.context_noise and cfg.context_noise_mode == "add":  # "label": clean frames at a noisy level's label
            context = obj.corrupt(context, torch.randn(context.shape, generator=gen, device=dev), ctx_level)
        has = torch.cat([context_has_action, torch.ones(b, 1, dtype=torch.bool, device=dev)], dim=1)
        levels = obj.levels(steps)
        x = obj.start((b, 1, *context.shape[2:]), gen, dev)
        un = has.clone()
        un[:, -1] = False  # the unconditional pass of guidance: the target's chunk dropped
        past: dict[bool, list[torch.Tensor]] = {}

        def predict_target(lv: float, conditional: bool) -> torch.Tensor:
            with autocast(cfg.precision, x.device.type):  # bf16 matmuls where asked; the prediction in fp32
                return _predict_target(lv, conditional).float()

        def _predict_target(lv: float, conditional: bool) -> torch.Tensor:
            """The network's output for the target frame: the context frames (causal, so independent of the target)
            run once per conditioning and are reused by every sampling step (``LatentVideoDiT.forward``)."""
            level = torch.cat([ctx_level, torch.full((b, 1), float(lv), device=dev)], dim=1)
            cond, ctx, pad = self.net.cond(obj.net_level(level), actions, steps_mask, has if conditional else un, text,
                                           pose)
            if conditional not in past:
                past[conditional] = []
                self.net.dit(obj.net_input(context, ctx_level), cond[:, :-1], _frames(ctx, 0, -1),
                             _frames(pad, 0, -1), keep=past[conditional])
            return self.net.dit(obj.net_input(x, level[:, -1:]), cond[:, -1:], _frames(ctx, -1, None),
                                _frames(pad, -1, None), past=past[conditional])

        for lv, nxt in zip(levels[:-1], levels[1:]):
            pred = predict_target(lv, True)
            if scale != 1.0:
                pred_u = predict_target(lv, False)
                pred = pred_u + scale * (pred - pred_u)
            x = obj.step(x, pred, lv, nxt)
        return x[:, 0]

    # ---- saving ----------------------------------------------------------------------------------------
    def meta(self) -> dict:
        return {"format": FORMAT, "model": self.name, "config": self.cfg.to_json(), "design": asdict(self.design),
                "views": list(self.views), "resolution": self.resolution, "vocabulary": self.vocabulary,
                "action_mean": self.action_mean.tolist(), "action_std": self.action_std.tolist(),
                **({"change_scale": self.change_scale} if self.change_scale is not None else {}),
                **({"pose_model": self.pose_model.to_json()} if self.pose_model is not None else {})}

    @classmethod
    def load(cls, directory: Path, config_class: type[LatentVideoConfig], design: Design,
             device: str | torch.device = "cpu") -> "LatentVideoModel":
        """A saved model, in eval mode, on ``device`` (its VAE too: a session encodes and decodes there)."""
        directory = Path(directory)
        path = directory / MODEL_JSON
        if not path.is_file():
            raise CheckpointError(f"{path}: missing; expected a trained latent video model in {directory}")
        try:
            meta = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise CheckpointError(f"{path}: not valid JSON ({e})") from None
        if meta.get("format") != FORMAT:
            raise CheckpointError(f"{path}: format {meta.get('format')!r}, this harness reads {FORMAT}")
        # a design key added later reads, in a checkpoint recorded without it, as the value it was trained under
        if {**DESIGN_LATER_KEYS, **(meta.get("design") or {})} != asdict(design):
            raise CheckpointError(f"{path}: trained with design {meta.get('design')}, this adapter is {asdict(design)}; "
                                  f"train this design (`harness train --model {meta.get('model', '?')} --restart`, "
                                  "or delete the directory)")
        cfg = config_from_table(config_class, meta["config"], f"{path}: config")
        vae = ConvVAE.load(directory / VAE_DIR)
        if design.pose and "pose_model" not in meta:
            raise CheckpointError(f"{path}: a pose-conditioned design without its pose model; train it again")
        pose = PoseModel.from_json(meta["pose_model"]) if design.pose else None
        model = cls(meta["model"], cfg, design, meta["views"], meta["resolution"], vae, meta["vocabulary"],
                    np.array(meta["action_mean"]), np.array(meta["action_std"]), pose)
        model.change_scale = meta.get("change_scale")
        if cfg.predict == "change" and model.change_scale is None:
            raise CheckpointError(f"{path}: a change-predicting model without its change_scale (training did not "
                                  "finish measuring it); train it again")
        load_checkpoint(directory, DENOISER, model.net)
        if cfg.ema_decay > 0:  # sampling reads the moving average of the weights, as the original does
            if not exists(directory, DENOISER_EMA):
                raise CheckpointError(f"{directory}: trained with ema_decay {cfg.ema_decay} but its weight EMA "
                                      f"({DENOISER_EMA}.*) is missing; train it again")
            load_checkpoint(directory, DENOISER_EMA, model.net)
        model.to(device)
        model.net.eval()
        return model
