"""Reproduction of the paper's claims, its figures, the paper's own numbers, and the
quick start that runs the main job on embedded defaults.

``report`` runs the reproduction (``options`` its options and budgets), ``results`` holds
its typed results (the content of results.json), ``claims`` the verdicts computed from
them, ``render`` the markdown report (no matplotlib), ``figures`` the plots, ``paper`` the
paper's numbers and ``quickstart`` the quick start.
"""
