"""Reproduction of the paper's claims, its figures, the paper's own numbers, and the
quick start that runs the main job on embedded defaults."""
