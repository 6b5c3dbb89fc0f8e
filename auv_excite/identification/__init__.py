"""Identification: output-error estimation with Cramér–Rao bounds, and the Monte Carlo
that checks the estimator against them."""
