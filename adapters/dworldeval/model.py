"""``DWorldEvalModel``: the tokenizers, the sequence layout and the transformer of one trained dWorldEval, and
the one function that turns a batch of contexts into token sequences (shared by training and inference, so
the two cannot drift).

A checkpoint directory holds (all safetensors + JSON):
    action_tokenizer*.json   FAST (BPE) + normalisation statistics     text_tokenizer.json
    image_tokenizer/         the LFQ autoencoder                         transformer.{safetensors,json}
    change_tokenizer/        with target_code "change": the change tokenizer of the future views
    model.json               config, views, layout
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from adapters.dworldeval.action_tokenizer import FastActionTokenizer
from adapters.dworldeval.change_tokenizer import ChangeTokenizer
from harness.checkpoints import load_checkpoint
from adapters.dworldeval.config import DWorldEvalConfig
from adapters.dworldeval.image_tokenizer import ImageTokenizer
from adapters.dworldeval.sequence import INDEX_DIGITS, SequenceLayout, Vocab, assemble, digits
from adapters.dworldeval.text_tokenizer import TextTokenizer
from adapters.dworldeval.transformer import MaskedDiffusionTransformer
from harness.config import config_from_table
from harness.errors import CheckpointError

MODEL_JSON = "model.json"
# Bumped whenever the transformer's parameters change meaning, so an older checkpoint is refused by name
# instead of failing inside load_state_dict. 2: shared current/target position embeddings, tied image head.
ARCHITECTURE = 2
IMAGE_DIR = "image_tokenizer"
CHANGE_DIR = "change_tokenizer"
TRANSFORMER = "transformer"


class DWorldEvalModel:
    def __init__(self, cfg: DWorldEvalConfig, views: tuple[str, ...], history_view: str, resolution: int,
                 image_tokenizer: ImageTokenizer, action_tokenizer: FastActionTokenizer,
                 text_tokenizer: TextTokenizer, action_len: int, change_tokenizer: ChangeTokenizer | None = None) -> None:
        self.cfg, self.views, self.history_view, self.resolution = cfg, tuple(views), history_view, resolution
        self.image, self.actions, self.text = image_tokenizer, action_tokenizer, text_tokenizer
        if (cfg.target_code == "change") != (change_tokenizer is not None):
            raise ValueError(f"change_tokenizer: expected one exactly when target_code is 'change' "
                             f"(target_code {cfg.target_code!r})")
        self.change = change_tokenizer
        if change_tokenizer is not None and change_tokenizer.tokens_shape(resolution) != \
                image_tokenizer.tokens_shape(resolution):
            raise ValueError("change_tokenizer: its cell grid must be the image tokenizer's (one target per cell)")
        h, w = image_tokenizer.tokens_shape(resolution)
        hh, hw = image_tokenizer.tokens_shape(cfg.history_resolution)
        self.layout = SequenceLayout(text_len=cfg.max_text_tokens, history_frames=cfg.history_frames,
                                     history_tokens=hh * hw, views=len(views), frame_tokens=h * w,
                                     action_len=action_len)
        self.vocab = Vocab(text_size=text_tokenizer.vocab_size, codebook_size=image_tokenizer.codebook_size,
                           action_size=action_tokenizer.vocab_size,
                           change_size=change_tokenizer.vocab_size if change_tokenizer is not None else 0)
        self.digit_ids = [text_tokenizer.encode_frame_index(d)[-1] for d in range(10)]
        # the init follows cfg.seed alone: without this it follows whatever drew from the global RNG earlier in
        # the process, and two trainings of one config (or of two seeds) start from uncontrolled weights
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.net = MaskedDiffusionTransformer(self.vocab, self.layout, cfg.d_model, cfg.layers, cfg.heads,
                                                  cfg.mlp_ratio, cfg.dropout, cfg.precision, copy_bias=cfg.copy_bias,
                                              action_broadcast=cfg.action_broadcast)
        if cfg.ordinal_action_init:  # a loaded checkpoint overwrites these rows with its trained ones
            self.net.init_ordinal_actions([self.vocab.action0 + i for i in action_tokenizer.base_symbol_ids()],
                                          torch.Generator().manual_seed(cfg.seed))
        self.truncated_action_chunks = 0  # chunks whose FAST encoding exceeded action_len (tail dropped)

    # ---- sequences -------------------------------------------------------------------------------------
    def action_tokens(self, chunks: list[np.ndarray]) -> list[list[int]]:
        """FAST ids per chunk; an encoding longer than the layout keeps its first ``action_len`` tokens — with
        frequency-major flattening that drops the finest temporal detail first — and is counted."""
        out = []
        for ids in self.actions.encode_batch([np.asarray(c, dtype=np.float32) for c in chunks]):
            if len(ids) > self.layout.action_len:
                self.truncated_action_chunks += 1
                ids = ids[: self.layout.action_len]
            out.append(list(ids))
        return out

    def sequences(self, instructions: list[np.ndarray], chunk: np.ndarray, history_index: np.ndarray,
                  history_codes: np.ndarray | None, current_codes: np.ndarray, actions: list[list[int]],
                  target_codes: np.ndarray | None = None, progress: np.ndarray | None = None) -> torch.Tensor:
        """Token ids int64 (b, n).

        ``instructions``: per sample text ids (``max_text_tokens``, padded); ``chunk``: int (b,) Δ;
        ``history_index``: int (b, K) absolute frame index of each keyframe, -1 where absent;
        ``history_codes``: int (b, K, hh*hw); ``current_codes``/``target_codes``: int (b, v, h*w);
        ``progress``: int (b,) progress class 0..10.
        """
        b, K = len(instructions), self.layout.history_frames
        present = history_index >= 0 if K else None
        idx = None
        if K:
            idx = np.zeros((b, K, INDEX_DIGITS), dtype=np.int64)
            for i in range(b):
                for k in range(K):
                    if present[i, k]:
                        idx[i, k] = digits(int(history_index[i, k]), self.digit_ids)
        chunk_digit = np.array([self.digit_ids[int(c) % 10] for c in chunk], dtype=np.int64)
        tokens = assemble(self.layout, self.vocab, np.stack(instructions), chunk_digit, idx, history_codes, present,
                          current_codes, actions, target_codes, progress)
        return torch.from_numpy(tokens)

    def encode_instruction(self, text: str) -> np.ndarray:
        """Text ids (``max_text_tokens``); the text tokenizer's padding becomes -1 (the sequence's [PAD])."""
        ids = np.asarray(self.text.encode_instruction(text, self.cfg.max_text_tokens), dtype=np.int64)
        return np.where(ids == self.text.pad_id, -1, ids)

    def encode_frames(self, frames: np.ndarray) -> np.ndarray:
        """uint8 (b, H, W, 3) -> codebook ids int64 (b, h*w)."""
        with torch.inference_mode():
            return self.image.encode(frames).reshape(frames.shape[0], -1).numpy().astype(np.int64)

    def decode_frames(self, codes: np.ndarray, resolution: int) -> np.ndarray:
        h, w = self.image.tokens_shape(resolution)
        with torch.inference_mode():
            return self.image.decode(torch.as_tensor(codes, dtype=torch.long).reshape(-1, h, w))

    def encode_changes(self, frames: np.ndarray, references: np.ndarray) -> np.ndarray:
        """uint8 (b, H, W, 3) future frames given references -> change tokens int64 (b, h*w) (NULL = ``vocab.null``)."""
        return self.change.encode(frames, references).reshape(len(frames), -1)

    def decode_targets(self, tokens: np.ndarray, references: np.ndarray) -> np.ndarray:
        """Future-view tokens int (b, h*w) -> uint8 frames (b, H, W, 3): image codes decoded on their own, or
        change tokens decoded onto ``references`` (uint8 (b, H, W, 3), the frames they change)."""
        if self.change is None:
            return self.decode_frames(tokens, self.resolution)
        h, w = self.change.tokens_shape(self.resolution)
        with torch.inference_mode():
            return self.change.decode(np.asarray(tokens).reshape(-1, h, w), references)

    # ---- files -----------------------------------------------------------------------------------------
    def meta(self) -> dict:
        return {"architecture": ARCHITECTURE, "config": self.cfg.to_json(), "views": list(self.views),
                "history_view": self.history_view, "resolution": self.resolution, "action_len": self.layout.action_len,
                "layout": asdict(self.layout), "vocab": asdict(self.vocab)}

    @property
    def device(self) -> torch.device:
        return next(self.net.parameters()).device

    def to(self, device: str | torch.device) -> "DWorldEvalModel":
        """Every network of the model (transformer, image and change tokenizer) on ``device``."""
        for net in (self.net, self.image, self.change):
            if net is not None:
                net.to(device)
        return self

    @classmethod
    def load(cls, directory: Path, with_weights: bool = True, device: str | torch.device = "cpu") -> "DWorldEvalModel":
        """A saved model on ``device`` (its tokenizers too: a rollout encodes and decodes every frame there)."""
        directory = Path(directory)
        meta = read_model_meta(directory)
        cfg = config_from_table(DWorldEvalConfig, meta["config"], f"{directory / MODEL_JSON} config")
        model = cls(cfg, tuple(meta["views"]), meta["history_view"], int(meta["resolution"]),
                    ImageTokenizer.load(directory / IMAGE_DIR), FastActionTokenizer.load(directory),
                    TextTokenizer.load(directory), int(meta["action_len"]),
                    ChangeTokenizer.load(directory / CHANGE_DIR) if cfg.target_code == "change" else None)
        if with_weights:
            load_checkpoint(directory, TRANSFORMER, model.net)
        model.to(device)
        model.net.eval()
        model.image.eval()
        if model.change is not None:
            model.change.eval()
        return model


def read_model_meta(directory: Path) -> dict:
    """``model.json`` of a checkpoint directory, refused by name when missing, corrupt or of another
    architecture version."""
    path = Path(directory) / MODEL_JSON
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing; not a dworldeval checkpoint directory") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from None
    found = meta.get("architecture", 1) if isinstance(meta, dict) else None
    if found != ARCHITECTURE:
        raise CheckpointError(
            f"{directory}: a dworldeval checkpoint of architecture {found}, this version reads {ARCHITECTURE}; "
            f"delete the directory (or its transformer.* files and complete.json to keep the tokenizers) "
            f"and train again")
    return meta
