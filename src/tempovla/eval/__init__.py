"""Evaluation: metrics across speeds and schedulers, tables, plots."""
