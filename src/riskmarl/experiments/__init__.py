"""Experiments: a run on disk (checkpoints, progress, resume), evaluation and its statistics,
the paper's protocol and its report."""
