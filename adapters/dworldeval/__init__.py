"""``dworldeval``: the paper's model — masked discrete diffusion over unified image, action, text and progress
tokens (Sec. 3, App. A), trained from scratch by the harness.

| module | what |
|---|---|
| ``image_tokenizer`` | MAGVIT-v2-style conv autoencoder with lookup-free quantization |
| ``action_tokenizer`` | FAST: DCT over the chunk, scale and round, frequency-major, BPE |
| ``text_tokenizer`` | instruction words, frame-index digits, the 11 progress tokens |
| ``sequence`` | the unified vocabulary and the flattened token layout |
| ``transformer`` | the bidirectional transformer with image and progress heads |
| ``diffusion`` | Eq. 1 (masked discrete diffusion) and confidence-based parallel decoding |
| ``model``, ``train``, ``adapter`` | one trained model, its training pipeline, the ``WorldModel`` adapter |
"""
