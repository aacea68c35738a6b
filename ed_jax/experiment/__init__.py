"""Experiments as a library: the config of a run, and a run trained, resumed and evaluated."""
