"""The LPIPS distance ``d(x, y)`` that every suite uses (DESIGN.md, "Metric definitions").

``d`` is the ``lpips`` package's LPIPS, AlexNet trunk, version 0.1, inputs in [-1, 1]. Its five linear layers
ship inside the package (``lpips/weights/v0.1/alex.pth``); the AlexNet trunk is torchvision's ImageNet AlexNet,
``alexnet-owt-7be5be79.pth`` in torch's hub cache. On a machine that has neither the file nor a network, the
trunk falls back to a *seeded random* initialisation -- only with a loud warning, and every output then names
the metric ``lpips[alex-random]`` (DESIGN.md: the two are never mixed in one table). ``require_pretrained=True``
or ``HARNESS_REQUIRE_PRETRAINED_LPIPS=1`` turns the fallback into :class:`LpipsUnavailableError`.

We load the trunk ourselves instead of letting ``lpips``/torchvision do it because (a) their loader would try
the network and print a traceback on every construction, and (b) we load with ``weights_only=True``: a
checkpoint in a cache directory is never unpickled without restriction.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import torch

from harness.errors import HarnessError

ALEXNET_URL = "https://download.pytorch.org/models/alexnet-owt-7be5be79.pth"
ALEXNET_FILE = "alexnet-owt-7be5be79.pth"
# torchvision names its checkpoints by the first 8 hex digits of their sha256; a download is checked against it.
ALEXNET_SHA256_PREFIX = "7be5be79"
# Seed of the random trunk: fixed so that lpips[alex-random] numbers are comparable between runs and machines.
RANDOM_BACKBONE_SEED = 0
# Smallest frame AlexNet's trunk accepts: conv1 (k11, s4, p2) and two 3x3/2 max-pools leave 1x1 at 31 pixels.
LPIPS_MIN_SIZE = 31
REQUIRE_ENV = "HARNESS_REQUIRE_PRETRAINED_LPIPS"

_CACHE: dict[tuple[bool, str], "LpipsNet"] = {}
_DOWNLOAD_TRIED = False  # "try a download once" per process: offline, every further try would fail the same way
_BANNER_SHOWN = False


class LpipsUnavailableError(HarnessError):
    """Pretrained AlexNet weights were required for LPIPS but cannot be had."""


class LpipsRandomBackboneWarning(UserWarning):
    """LPIPS runs on a seeded random AlexNet trunk; its numbers are ``lpips[alex-random]``, not ``lpips[alex]``."""


def alexnet_path() -> Path:
    """Where torchvision keeps the ImageNet AlexNet weights: ``<torch.hub.get_dir()>/checkpoints/<file>``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / ALEXNET_FILE


def _require_from_env() -> bool:
    return os.environ.get(REQUIRE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


class LpipsNet:
    """A constructed LPIPS model plus the name its numbers carry.

    Attributes: ``model`` (the ``lpips.LPIPS`` module, eval mode, no grad), ``name`` (``"lpips[alex]"`` or
    ``"lpips[alex-random]"``), ``pretrained`` (bool), ``device`` (``torch.device``).

    The forward pass reuses the package's modules (trunk slices, linear layers) but fuses two steps of
    ``lpips.LPIPS.forward``, which is why it is as fast as the raw call even with the uint8 conversion on top:
    the input scaling ``(x - shift) / scale`` is folded into the uint8 -> float conversion (one multiply-add),
    and both images go through the trunk in one batch. ``spatial_average(lin(diff))`` is computed as
    ``lin(spatial_average(diff))`` -- the same number, since a 1x1 convolution without bias is linear.
    """

    def __init__(self, model: torch.nn.Module, name: str, pretrained: bool, device: torch.device):
        self.model, self.name, self.pretrained, self.device = model, name, pretrained, device
        shift = model.scaling_layer.shift.reshape(3).double()
        scale = model.scaling_layer.scale.reshape(3).double()
        # Sec. "d(x, y)": x01 = u8 / 127.5 - 1, then (x01 - shift) / scale  ==  u8 * a + b.
        self._u8_mul = (1.0 / (127.5 * scale)).float().reshape(1, 3, 1, 1).to(device)
        self._u8_add = ((-1.0 - shift) / scale).float().reshape(1, 3, 1, 1).to(device)
        self._f_mul = (1.0 / scale).float().reshape(1, 3, 1, 1).to(device)
        self._f_add = (-shift / scale).float().reshape(1, 3, 1, 1).to(device)
        # (L, C_l) weights of the five 1x1 linear layers, flattened once.
        self._lin_w = [lin.model[-1].weight.detach().reshape(-1) for lin in model.lins]

    def __repr__(self) -> str:
        return f"LpipsNet(name={self.name!r}, device={str(self.device)!r})"

    def _distance_scaled(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """LPIPS of already-scaled inputs ``a, b`` (N, 3, H, W) float32 -> (N,) float32."""
        n, h, w = a.shape[0], a.shape[2], a.shape[3]
        if h < LPIPS_MIN_SIZE or w < LPIPS_MIN_SIZE:
            raise ValueError(
                f"x: expected frames of at least {LPIPS_MIN_SIZE}x{LPIPS_MIN_SIZE} for LPIPS' AlexNet, got {h}x{w}"
            )
        feats = self.model.net(torch.cat([a, b], 0))
        total = None
        for f, w in zip(feats, self._lin_w):
            # lpips.normalize_tensor: unit length over channels, eps 1e-10 added to the norm.
            f = f / (torch.sqrt(torch.sum(f * f, dim=1, keepdim=True)) + 1e-10)
            diff = (f[:n] - f[n:]).square_().mean(dim=(2, 3))  # (N, C_l)
            term = diff @ w
            total = term if total is None else total + term
        return total

    def distance(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``d(x, y)`` for float tensors in [-1, 1] units.

        Args: ``x, y`` float (N, 3, H, W), same shape; values need not lie in [-1, 1] (ΔLPIPS feeds
        RMS-normalised difference images, Sec. 4.2.1). Returns float32 (N,) on ``self.device``.
        """
        with torch.inference_mode():
            x = x.to(self.device, torch.float32)
            y = y.to(self.device, torch.float32)
            return self._distance_scaled(x * self._f_mul + self._f_add, y * self._f_mul + self._f_add)

    def distance_uint8(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``d(x / 127.5 - 1, y / 127.5 - 1)`` for uint8 (N, H, W, 3) tensors (channels last). Returns (N,)."""
        with torch.inference_mode():
            a = x.to(self.device).permute(0, 3, 1, 2).float().mul_(self._u8_mul).add_(self._u8_add)
            b = y.to(self.device).permute(0, 3, 1, 2).float().mul_(self._u8_mul).add_(self._u8_add)
            return self._distance_scaled(a, b)


def _features_state(path: Path) -> dict[str, torch.Tensor]:
    """The ``features.*`` tensors of a torchvision AlexNet checkpoint, loaded without unrestricted unpickling."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a state dict, got {type(state).__name__}")
    return {k[len("features."):]: v for k, v in state.items() if k.startswith("features.")}


def _load_trunk(model: torch.nn.Module, features: dict[str, torch.Tensor], path: Path) -> None:
    """Copy torchvision's ``features.<i>.*`` into lpips' slices (``net.slice<s>.<i>.*`` keeps index ``i``)."""
    own = dict(model.net.named_parameters())
    loaded = 0
    for key, param in own.items():
        sub = key.split(".", 1)[1]  # "slice2.3.weight" -> "3.weight" == torchvision "features.3.weight"
        if sub not in features:
            raise ValueError(f"{path}: has no 'features.{sub}' (is it torchvision's AlexNet checkpoint?)")
        src = features[sub]
        if tuple(src.shape) != tuple(param.shape):
            raise ValueError(f"{path}: 'features.{sub}' has shape {tuple(src.shape)}, expected {tuple(param.shape)}")
        with torch.no_grad():
            param.copy_(src)
        loaded += 1
    if loaded == 0:
        raise ValueError(f"{path}: no AlexNet trunk parameters found")


def _build_model() -> torch.nn.Module:
    """``lpips.LPIPS`` (alex, v0.1) with the seeded random trunk and the package's v0.1 linear layers."""
    import lpips

    with torch.random.fork_rng(devices=[]), warnings.catch_warnings():
        # torchvision's "pretrained is deprecated" warnings come from lpips' own call, not from our code.
        warnings.simplefilter("ignore", UserWarning)
        torch.manual_seed(RANDOM_BACKBONE_SEED)
        model = lpips.LPIPS(net="alex", version="0.1", pretrained=False, pnet_rand=True, verbose=False)
    lin_path = Path(lpips.__file__).resolve().parent / "weights" / "v0.1" / "alex.pth"
    lin_state = torch.load(lin_path, map_location="cpu", weights_only=True)
    missing = [k for k in (f"lin{i}.model.1.weight" for i in range(5)) if k not in lin_state]
    if missing:
        raise LpipsUnavailableError(f"{lin_path}: the lpips package's linear layers lack {missing}")
    model.load_state_dict(lin_state, strict=False)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def _unavailable_message(path: Path, reason: str) -> str:
    return (
        f"Pretrained AlexNet weights for LPIPS are required but unavailable ({reason}). Put the file at {path} "
        f"(download {ALEXNET_URL} on a machine with network access), or drop require_pretrained / "
        f"{REQUIRE_ENV}=1 to accept the seeded random trunk, reported as lpips[alex-random]."
    )


def _caller_level() -> int:
    """``stacklevel`` of the first frame outside this package, so the warning points at the user's call."""
    f, level = sys._getframe(2), 2  # frame 2 = the caller of _warn_random
    while f is not None and f.f_globals.get("__name__", "").partition(".")[0] == "metrics":
        f, level = f.f_back, level + 1
    return level


def _warn_random(path: Path, reason: str) -> None:
    global _BANNER_SHOWN
    msg = (
        f"LPIPS falls back to a seeded random AlexNet trunk (seed {RANDOM_BACKBONE_SEED}) because {reason}; "
        f"its numbers are named lpips[alex-random] and are NOT comparable to lpips[alex] or to the paper. "
        f"Put {ALEXNET_URL} at {path} to use the real metric."
    )
    warnings.warn(msg, LpipsRandomBackboneWarning, stacklevel=_caller_level())
    if not _BANNER_SHOWN:  # stderr banner once per process: warnings may be filtered, this may not be missed
        _BANNER_SHOWN = True
        bar = "!" * 78
        print(
            f"\n{bar}\n!! LPIPS: RANDOM AlexNet trunk -- metric is lpips[alex-random], not lpips[alex]\n"
            f"!! reason: {reason}\n!! fix: put {ALEXNET_URL}\n!!      at {path}\n{bar}\n",
            file=sys.stderr,
        )


def _construct(require: bool, device: torch.device) -> LpipsNet:
    global _DOWNLOAD_TRIED
    path = alexnet_path()
    reason = None
    if not path.is_file() and not _DOWNLOAD_TRIED:
        _DOWNLOAD_TRIED = True
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.hub.download_url_to_file(ALEXNET_URL, str(path), hash_prefix=ALEXNET_SHA256_PREFIX, progress=False)
        except Exception as e:  # offline: URLError/OSError; a bad download: RuntimeError (hash)
            reason = f"{path} does not exist and downloading it failed ({type(e).__name__}: {e})"
    features = None
    if path.is_file():
        try:
            features = _features_state(path)
        except Exception as e:  # a truncated or foreign file must not silently become the real metric
            reason = f"{path} could not be loaded ({type(e).__name__}: {e})"
    elif reason is None:
        reason = f"{path} does not exist (download already failed in this process)"
    if features is None and require:
        raise LpipsUnavailableError(_unavailable_message(path, reason))
    model = _build_model()
    if features is not None:
        try:
            _load_trunk(model, features, path)
        except ValueError as e:
            if require:
                raise LpipsUnavailableError(_unavailable_message(path, str(e))) from e
            features, reason = None, str(e)
            model = _build_model()  # a partial copy would be neither backbone
    if features is None:
        _warn_random(path, reason)
    name = "lpips[alex]" if features is not None else "lpips[alex-random]"
    return LpipsNet(model.to(device), name, features is not None, device)


def lpips_net(require_pretrained: bool = False, device: str | torch.device = "cpu") -> LpipsNet:
    """The per-process cached LPIPS model (built on first use; see the module docstring for the fallback).

    Args: ``require_pretrained``: raise :class:`LpipsUnavailableError` instead of falling back to the random
    trunk (also set by the env var ``HARNESS_REQUIRE_PRETRAINED_LPIPS=1``); ``device``: where it runs.
    """
    require = bool(require_pretrained) or _require_from_env()
    dev = torch.device(device)
    key = (require, str(dev))
    net = _CACHE.get(key)
    if net is None:
        net = _CACHE[key] = _construct(require, dev)
    return net


def backbone_name(require_pretrained: bool = False, device: str | torch.device = "cpu") -> str:
    """``"lpips[alex]"`` or ``"lpips[alex-random]"``: the name of the net :func:`lpips_net` gives."""
    return lpips_net(require_pretrained, device).name


def clear_cache() -> None:
    """Forget the cached nets, the download attempt and the banner (for tests that change the hub dir)."""
    global _DOWNLOAD_TRIED, _BANNER_SHOWN
    _CACHE.clear()
    _DOWNLOAD_TRIED = False
    _BANNER_SHOWN = False
