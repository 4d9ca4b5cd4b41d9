"""``dworldeval``: the paper's model — masked discrete diffusion over unified image, action, text and progress
tokens (Sec. 3, App. A), trained from scratch by the harness."""
