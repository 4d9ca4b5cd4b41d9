"""``ctrlworld``: a Ctrl-World-style latent video-diffusion world model (``adapter.py`` says what follows the
original and what is scaled down); the shared backbone is ``adapters/latent_diffusion``."""
