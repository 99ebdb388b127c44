"""Evaluation and reporting: the algorithm registry, episode runs and their JSONL logs, the tables and
plots, paired comparisons, the paper's printed numbers and the `mapf-hybrid` CLI."""
