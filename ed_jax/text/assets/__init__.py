"""Package data of ed_jax.text: the bundled BPE vocabulary (a package, so wheels ship it)."""
