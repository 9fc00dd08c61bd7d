"""Experiments: a run on disk (checkpoints, progress, resume), the results' layout on disk,
evaluation and its statistics, the paper's protocol, and its tables, plots and report
(docs/usage.md, "Where the code is")."""
