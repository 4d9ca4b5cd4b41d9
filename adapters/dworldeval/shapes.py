"""A dWorldEval at a profile's shapes without a dataset: the tokenizers fitted on toy inputs, the weights
untrained, on any device (``meta`` included: shapes only). The meta-device tests and ``harness plan`` build
the paper profile's model with it; nothing here is used to train or score a model."""

from __future__ import annotations

import numpy as np
import torch

from harness.config import Profile

TOY_INSTRUCTIONS = ["push the puck to the goal", "open the drawer"]


def model_at(profile: Profile, device: str = "meta", action_dim: int = 4):
    """(``DWorldEvalModel`` of ``profile``'s ``[models.dworldeval]`` shapes on ``device``, its config, the
    profile's data config). The action segment is sized for every chunk (``action_slots`` "bound")."""
    from adapters.dworldeval.action_tokenizer import FastActionTokenizer
    from adapters.dworldeval.image_tokenizer import ImageTokenizer, ImageTokenizerConfig
    from adapters.dworldeval.model import DWorldEvalModel
    from adapters.dworldeval.text_tokenizer import TextTokenizer

    cfg, data = profile.model_config("dworldeval"), profile.data
    rng = np.random.default_rng(0)
    chunks = [rng.normal(size=(int(rng.integers(cfg.chunk_min, cfg.chunk_max + 1)), action_dim)).astype(np.float32)
              for _ in range(64)]
    fast = FastActionTokenizer().fit(chunks, vocab_size=64, scale=cfg.fast_scale)
    text = TextTokenizer().fit(TOY_INSTRUCTIONS)
    image = ImageTokenizer(ImageTokenizerConfig(channels=cfg.tokenizer_channels, res_blocks=cfg.tokenizer_res_blocks,
                                                lfq_bits=cfg.lfq_bits))
    change = None
    if cfg.target_code == "change":
        from adapters.dworldeval.change_tokenizer import ChangeTokenizer, ChangeTokenizerConfig

        change = ChangeTokenizer(ChangeTokenizerConfig(channels=cfg.tokenizer_channels,
                                                       res_blocks=cfg.tokenizer_res_blocks, lfq_bits=cfg.change_lfq_bits,
                                                       unroll=cfg.change_unroll))
    action_len = fast.max_tokens(cfg.chunk_max, guaranteed=True)
    model = DWorldEvalModel(cfg, tuple(data.views), data.views[0], data.resolution, image, fast, text, action_len,
                            change)
    return model.to(device), cfg, data


def batch_at(model, cfg, b: int, action_dim: int = 4) -> torch.Tensor:
    """Clean training sequences int64 (b, n) on the host: random codes, the longest chunks, full memory."""
    rng = np.random.default_rng(1)
    layout, K = model.layout, cfg.history_frames
    codes = model.image.codebook_size
    chunks = [rng.normal(size=(cfg.chunk_max, action_dim)).astype(np.float32) for _ in range(b)]
    return model.sequences(
        [model.encode_instruction(TOY_INSTRUCTIONS[0])] * b, np.full(b, cfg.chunk_max),
        np.tile(np.arange(K, dtype=np.int64) * cfg.chunk_max, (b, 1)),
        rng.integers(0, codes, (b, K, layout.history_tokens)) if K else None,
        rng.integers(0, codes, (b, layout.views, layout.frame_tokens)), model.action_tokens(chunks),
        rng.integers(0, codes, (b, layout.views, layout.frame_tokens)), rng.integers(0, 11, b))
