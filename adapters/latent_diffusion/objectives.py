"""The three denoising objectives and their samplers, one per baseline's original.

Every objective works on a continuous noise ``level`` per frame (float (b, f)) and maps it to what the network
is told (``net_level``, fed to its sinusoidal embedding). A frame at ``clean_level`` is the context as it is.

| objective | corruption x_t | network predicts | sampler | used by |
|---|---|---|---|---|
| ``VPrediction`` | α x0 + σ ε, α = cos(πu/2), σ = sin(πu/2), u ∈ [0, 1] | v = α ε − σ x0 | DDIM (deterministic) | WorldGym |
| ``EDM`` | x0 + σ ε, ln σ ~ N(0.7, 1.6²) (SVD's) | F with D = c_skip x + c_out F(c_in x) | Euler on Karras σ's, CFG | Ctrl-World |
| ``FlowMatching`` | (1 − t) x0 + t ε, t ~ logit-N(0, 1) | velocity ε − x0 | Euler from t = 1 to 0 | WorldEval |

Latents are scaled to unit variance (``vae.py``), so EDM's σ_data is 1. Levels and noise are drawn on ``device``
(the model's) with a generator for that device (``harness.compute.device_generator``): a CUDA generator cannot
draw on the CPU, and noise drawn on the host would be copied over at every step.
"""

from __future__ import annotations

import math

import torch


class Objective:
    name = ""
    clean_level = 0.0

    def sample_level(self, shape, gen: torch.Generator, device: torch.device | str | None = None) -> torch.Tensor:
        raise NotImplementedError

    def corrupt(self, x0, noise, level) -> torch.Tensor:
        raise NotImplementedError

    def net_input(self, x, level) -> torch.Tensor:
        return x

    def net_level(self, level) -> torch.Tensor:
        return level

    def target(self, x0, noise, level) -> torch.Tensor:
        raise NotImplementedError

    def levels(self, steps: int) -> list[float]:
        """The decreasing levels a sampler visits, from pure noise to ``clean_level`` (steps + 1 values)."""
        raise NotImplementedError

    def start(self, shape, gen: torch.Generator, device: torch.device | str | None = None) -> torch.Tensor:
        return torch.randn(shape, generator=gen, device=device)

    def step(self, x, pred, level: float, next_level: float) -> torch.Tensor:
        """One sampler update of x at ``level`` given the network's prediction."""
        raise NotImplementedError



def _view(level, x: torch.Tensor) -> torch.Tensor:
    """A level per sample or per frame (b,) / (b, f), or a float, broadcast against x (b, f, ...)."""
    level = torch.as_tensor(level, dtype=x.dtype, device=x.device)
    while level.dim() < x.dim():
        level = level[..., None]
    return level


class VPrediction(Objective):
    """Continuous-time cosine schedule, v-prediction (Salimans & Ho 2022), DDIM sampling."""

    name = "v-prediction (cosine schedule), DDIM"

    def sample_level(self, shape, gen, device=None):
        return torch.rand(shape, generator=gen, device=device)

    @staticmethod
    def _ab(level, x):
        u = _view(level, x)
        return torch.cos(u * math.pi / 2), torch.sin(u * math.pi / 2)

    def corrupt(self, x0, noise, level):
        a, s = self._ab(level, x0)
        return a * x0 + s * noise

    def target(self, x0, noise, level):
        a, s = self._ab(level, x0)
        return a * noise - s * x0

    def levels(self, steps):
        return [1.0 - i / steps for i in range(steps + 1)]

    def step(self, x, pred, level, next_level):
        a, s = math.cos(level * math.pi / 2), math.sin(level * math.pi / 2)
        x0, eps = a * x - s * pred, s * x + a * pred
        a2, s2 = math.cos(next_level * math.pi / 2), math.sin(next_level * math.pi / 2)
        return a2 * x0 + s2 * eps


class EDM(Objective):
    """Karras et al. 2022: preconditioned denoiser, log-normal σ in training, Euler steps on the ρ = 7 grid."""

    name = "EDM (preconditioned), Euler"
    # ln σ ~ N(0.7, 1.6²): Stable Video Diffusion's schedule (which Ctrl-World fine-tunes), shifted towards more
    # noise than EDM's image default N(−1.2, 1.2²). Under the image default only ~3% of windows have σ > 3, the
    # regime where the actions decide the frame, and Ctrl-World learnt no action gap in 2100 updates.
    sigma_data, p_mean, p_std = 1.0, 0.7, 1.6
    sigma_min, sigma_max, rho = 0.002, 80.0, 7.0
    clean_level = 0.0

    def sample_level(self, shape, gen, device=None):
        return torch.exp(self.p_mean + self.p_std * torch.randn(shape, generator=gen, device=device))

    def corrupt(self, x0, noise, level):
        return x0 + _view(level, x0) * noise

    def _c(self, level, x):
        s, sd = _view(level, x), self.sigma_data
        c_skip = sd ** 2 / (s ** 2 + sd ** 2)
        c_out = s * sd / (s ** 2 + sd ** 2).sqrt()
        c_in = 1 / (s ** 2 + sd ** 2).sqrt()
        return c_skip, c_out, c_in

    def net_input(self, x, level):
        return x * self._c(level, x)[2]

    def net_level(self, level):
        return torch.log(torch.as_tensor(level).clamp_min(self.sigma_min)) / 4

    def target(self, x0, noise, level):
        # the network's F that makes D = c_skip x + c_out F equal x0 (unit weight on F is EDM's λ(σ) on D)
        c_skip, c_out, _ = self._c(level, x0)
        return (x0 - c_skip * self.corrupt(x0, noise, level)) / c_out

    def denoised(self, x, pred, level):
        c_skip, c_out, _ = self._c(level, x)
        return c_skip * x + c_out * pred

    def levels(self, steps):
        lo, hi, r = self.sigma_min ** (1 / self.rho), self.sigma_max ** (1 / self.rho), self.rho
        return [(hi + i / (steps - 1) * (lo - hi)) ** r for i in range(steps)] + [0.0]

    def start(self, shape, gen, device=None):
        return torch.randn(shape, generator=gen, device=device) * self.sigma_max

    def step(self, x, pred, level, next_level):
        d = (x - self.denoised(x, pred, level)) / level  # dx/dσ of the probability-flow ODE
        return x + (next_level - level) * d


class FlowMatching(Objective):
    """Rectified flow (Lipman et al. 2023, Liu et al. 2023): straight paths, logit-normal t, Euler sampling."""

    name = "flow matching, Euler"

    def sample_level(self, shape, gen, device=None):
        return torch.sigmoid(torch.randn(shape, generator=gen, device=device))

    def corrupt(self, x0, noise, level):
        t = _view(level, x0)
        return (1 - t) * x0 + t * noise

    def target(self, x0, noise, level):
        return noise - x0

    def levels(self, steps):
        return [1.0 - i / steps for i in range(steps + 1)]

    def step(self, x, pred, level, next_level):
        return x + (next_level - level) * pred


OBJECTIVES = {"v-prediction": VPrediction, "edm": EDM, "flow-matching": FlowMatching}


def make_objective(name: str) -> Objective:
    if name not in OBJECTIVES:
        raise ValueError(f"objective {name!r}: expected one of {sorted(OBJECTIVES)}")
    return OBJECTIVES[name]()
