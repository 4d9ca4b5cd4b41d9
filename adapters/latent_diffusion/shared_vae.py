"""Where the baselines' shared VAE lives and how a baseline gets it.

One VAE per (profile, dataset recipe hash, VAE architecture): ``$HARNESS_CACHE/checkpoints/latent-vae/<profile>-<dataset
hash>-<architecture hash>/``. The first baseline trained on a dataset trains it (resumably); the others find it
finished and reuse it. Each baseline's checkpoint keeps its own copy in ``vae/`` (hard-linked where the file
system allows), so a checkpoint directory is complete on its own and can be shipped or moved.

The latents of the training frames are cached per VAE *weights* (``latents_dir``), not per shared directory: a
checkpoint installed from the repository brings a VAE that another machine trained, and no shared VAE exists here;
its latents must be its own VAE's, and a locally trained shared VAE's must not be read for it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

from adapters.latent_diffusion.vae import CHECKPOINT, SUMMARY_FILE, VAEConfig, is_trained, train_vae
from harness.paths import CHECKPOINTS, default_cache

VAE_DIR = "vae"  # inside a baseline's checkpoint
VAE_FILES = (f"{CHECKPOINT}.json", f"{CHECKPOINT}.safetensors", SUMMARY_FILE)


def shared_vae_dir(profile: str, recipe_hash: str, cfg: VAEConfig) -> Path:
    return default_cache() / CHECKPOINTS / "latent-vae" / f"{profile}-{recipe_hash}-{cfg.architecture_hash()}"


def latents_dir(profile: str, recipe_hash: str, vae_dir: Path) -> Path:
    """Where the latents that the VAE in ``vae_dir`` gives this dataset are cached (created): named by a digest of
    its weights, so that baselines holding the same VAE share them and no other VAE's are ever read."""
    digest = hashlib.sha256(Path(vae_dir, f"{CHECKPOINT}.safetensors").read_bytes()).hexdigest()[:16]
    out = default_cache() / CHECKPOINTS / "latent-vae" / f"{profile}-{recipe_hash}-latents-{digest}"
    out.mkdir(parents=True, exist_ok=True)
    return out


def ensure_vae(reader, cfg: VAEConfig, profile: str, checkpoint: Path, show_progress: bool = True, log=print,
               device: str = "cpu") -> dict:
    """The baseline's ``checkpoint/vae`` (trained on ``device``, or copied from the shared one); returns the VAE's
    summary."""
    import json

    own = Path(checkpoint) / VAE_DIR
    if is_trained(own):
        return json.loads((own / SUMMARY_FILE).read_text())
    shared = shared_vae_dir(profile, reader.recipe_hash, cfg)
    if is_trained(shared):
        log(f"latent VAE: reusing the one trained for this dataset ({shared})")
    else:
        log(f"latent VAE: training the baselines' shared VAE into {shared}")
        train_vae(reader, cfg, shared, reader.views, show_progress=show_progress, log=log, device=device)
    tmp = own.with_name(own.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for f in shared.iterdir():  # the VAE itself: not its optimizer state, not the latent cache beside it
        if f.name in VAE_FILES:
            try:
                os.link(f, tmp / f.name)
            except OSError:
                shutil.copy2(f, tmp / f.name)
    shutil.rmtree(own, ignore_errors=True)
    tmp.rename(own)
    return json.loads((own / SUMMARY_FILE).read_text())
