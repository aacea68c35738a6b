"""Package data of ed_jax.embodied: the bundled ESPNetv2 Cityscapes segmenter (ONNX, MIT).

See NOTICE.md for its provenance, licence and sha256.
"""
