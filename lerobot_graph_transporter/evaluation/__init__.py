"""Evaluation: the paper's imitation error, success rates with intervals, and the reproduction."""
