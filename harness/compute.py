"""What the compute device can do, asked once per process (``harness doctor`` reports it; trainable adapters
pick their precision from it)."""

from __future__ import annotations

import functools

import torch

from harness.errors import ConfigError


@functools.cache
def bf16_matmuls_are_fast(device_type: str) -> bool:
    """Whether bfloat16 autocast speeds up ``device_type`` ("cuda" or "cpu"): CUDA with bf16, or a CPU with
    AMX / AVX512-BF16 (measured on this project's 2-core Xeon: a d = 128 dWorldEval training step 450 -> 308 ms,
    d = 192 713 -> 400 ms)."""
    if device_type.startswith("cuda"):
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    cpu = torch.cpu
    return any(getattr(cpu, f, lambda: False)() for f in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


#: what ``--device`` accepts besides a torch device name: CUDA when torch sees a GPU, else the CPU
AUTO = "auto"


def resolve_device(name: str | None = AUTO) -> str:
    """The torch device a run computes on: ``auto`` (CUDA when torch sees a GPU, else ``cpu``), ``cpu``,
    ``cuda``, ``cuda:N`` or ``meta`` (shapes only: the tests that catch a tensor left on the CPU). A CUDA device
    that is not there is refused by name, not left to fail deep inside a model."""
    name = AUTO if name in (None, "") else str(name)
    if name == AUTO:
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"device {name!r}: expected auto, cpu, cuda, cuda:N or meta") from None
    if device.type not in ("cpu", "cuda", "meta"):
        raise ConfigError(f"device {name!r}: expected auto, cpu, cuda, cuda:N or meta (not {device.type})")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device {name!r}: torch sees no CUDA GPU on this machine (torch {torch.__version__}, "
                              f"built for CUDA {torch.version.cuda}); use --device cpu or auto")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s), "
                              f"cuda:0 to cuda:{torch.cuda.device_count() - 1}")
    return str(device)


def device_generator(device: str | torch.device, seed: int) -> torch.Generator:
    """A seeded generator that draws on ``device``: on CUDA a CUDA generator (noise drawn where the model is, not
    copied over from the host); on the CPU, and on ``meta`` (which has none and ignores it), a CPU one."""
    device = torch.device(device)
    gen = torch.Generator(device=device) if device.type == "cuda" else torch.Generator()
    return gen.manual_seed(int(seed))


def autocast_dtype(precision: str, device_type: str) -> torch.dtype | None:
    """``precision`` "auto" (bf16 where it is fast), "bf16" or "fp32" -> the autocast dtype, None for fp32 (and on
    ``meta``, which has no autocast: its tensors carry shapes only)."""
    if device_type == "meta" or precision == "fp32" or (precision == "auto" and not bf16_matmuls_are_fast(device_type)):
        return None
    return torch.bfloat16


def autocast(precision: str, device_type: str):
    """The autocast context of ``precision`` on ``device_type`` (a no-op context for fp32): weights stay fp32,
    matmuls run in bf16 where asked."""
    import contextlib

    dtype = autocast_dtype(precision, device_type)
    return torch.autocast(device_type, dtype=dtype) if dtype is not None else contextlib.nullcontext()
