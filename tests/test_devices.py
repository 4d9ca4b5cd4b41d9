"""``--device``: resolved once, refused by name when the machine lacks it, before anything runs."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from harness.compute import device_generator, resolve_device
from harness.errors import ConfigError


def test_auto_is_cuda_when_torch_sees_a_gpu_and_names_are_checked():
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device(None) == resolve_device("auto")
    assert resolve_device("cpu") == "cpu" and resolve_device("meta") == "meta"
    for bad in ("gpu", "mps", "cuda:x"):
        with pytest.raises(ConfigError, match="expected auto, cpu, cuda, cuda:N or meta"):
            resolve_device(bad)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="torch sees no CUDA GPU"):
            resolve_device("cuda:0")


def test_device_generator_draws_where_the_model_is():
    a = torch.randn(3, generator=device_generator("cpu", 7))
    b = torch.randn(3, generator=device_generator("cpu", 7))
    assert torch.equal(a, b)
    assert torch.randn(3, generator=device_generator("meta", 7), device="meta").device.type == "meta"
    if torch.cuda.is_available():
        assert device_generator("cuda", 7).device.type == "cuda"


@pytest.mark.skipif(torch.cuda.is_available(), reason="the machine has a GPU")
def test_cli_refuses_a_missing_gpu_before_generating_anything(tmp_path):
    env_cache = {"HARNESS_CACHE": str(tmp_path / "cache")}
    import os

    out = subprocess.run([sys.executable, "-m", "harness.cli", "train", "--model", "dworldeval", "--profile", "smoke",
                          "--device", "cuda"], capture_output=True, text=True, env={**os.environ, **env_cache},
                         timeout=120)
    assert out.returncode != 0
    assert "device 'cuda': torch sees no CUDA GPU" in out.stderr
    assert not (tmp_path / "cache" / "datasets").exists()  # refused before the dataset was generated
