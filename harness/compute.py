"""What the compute device can do, asked once per process (``harness doctor`` reports it; trainable adapters
pick their precision from it)."""

from __future__ import annotations

import functools

import torch


@functools.cache
def bf16_matmuls_are_fast(device_type: str) -> bool:
    """Whether bfloat16 autocast speeds up ``device_type`` ("cuda" or "cpu"): CUDA with bf16, or a CPU with
    AMX / AVX512-BF16 (measured on this project's 2-core Xeon: a d = 128 dWorldEval training step 450 -> 308 ms,
    d = 192 713 -> 400 ms)."""
    if device_type.startswith("cuda"):
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    cpu = torch.cpu
    return any(getattr(cpu, f, lambda: False)() for f in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))
