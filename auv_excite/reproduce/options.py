"""What a reproduction is asked to do: its options, the work budgets, and its error.

:data:`FULL` is the budget of ``auv-excite reproduce``, :data:`QUICK` that of ``--quick``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from auv_excite.core.errors import AuvExciteError

__all__ = ["FULL", "QUICK", "Budget", "ReproduceError", "ReproduceOptions"]


class ReproduceError(AuvExciteError):
    """The reproduction was asked for something it cannot do."""


@dataclass(frozen=True)
class Budget:
    """How much work each part gets. ``QUICK`` and ``FULL`` are the two used.

    Attributes
    ----------
    sway_particles, sway_iterations, sway_samples : int
        PSO swarm, moves and prior samples k of the sway designs.
    sixdof_particles, sixdof_iterations, sixdof_samples, sixdof_constraint_samples : int
        The same for the 6-DOF robust design (if it is designed, not reused).
    rescore, check : int
        Prior draws re-scoring a new design's criterion / checking its constraint.
    sway_runs : int
        Monte Carlo runs of each sway campaign (Tables 2 and 3; paper 1000).
    sixdof_runs : int
        Monte Carlo runs of each 6-DOF campaign (Table 4, Fig. 10).
    prior_draws : int
        Prior draws of the expected criterion in the input comparisons.
    """

    sway_particles: int
    sway_iterations: int
    sway_samples: int
    sixdof_particles: int
    sixdof_iterations: int
    sixdof_samples: int
    sixdof_constraint_samples: int
    rescore: int
    check: int
    sway_runs: int
    sixdof_runs: int
    prior_draws: int

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (isinstance(v, int) and v >= 1):
                raise ReproduceError(f"Budget.{k} must be an int >= 1, got {v!r}")


FULL = Budget(40, 200, 20, 30, 100, 8, 64, 1000, 1000, 1000, 200, 40)
QUICK = Budget(16, 40, 6, 8, 3, 2, 8, 100, 200, 40, 6, 6)


@dataclass(frozen=True)
class ReproduceOptions:
    """Options of one reproduction.

    Attributes
    ----------
    out : Path
        Report folder (created).
    quick : bool
        Use :data:`QUICK` instead of :data:`FULL`.
    seed : int
        Base seed; designs, signals and Monte Carlo campaigns derive theirs from it.
    redesign : bool
        Design every input now instead of reusing profiles.
    designs_dir : Path, optional
        Folder of profiles to reuse first (``sway-optimal.json``, ``sway-robust.json``,
        ``sway-minimax.json``, ``6dof-robust.json``).
    workers : int
        CPU workers for the designs and Monte Carlo campaigns (>= 1).
    """

    out: Path
    quick: bool = False
    seed: int = 0
    redesign: bool = False
    designs_dir: Path | None = None
    workers: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        if self.designs_dir is not None:
            object.__setattr__(self, "designs_dir", Path(self.designs_dir))
            if not self.designs_dir.is_dir():
                what = "is not a directory" if self.designs_dir.exists() else "does not exist"
                raise ReproduceError(
                    f"--designs {str(self.designs_dir)!r} {what}; give a folder of design "
                    "profiles (sway-optimal.json, sway-robust.json, sway-minimax.json, "
                    "6dof-robust.json), or leave out --designs to use the shipped ones"
                )
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ReproduceError(f"seed must be a non-negative int, got {self.seed!r}")
        if not (isinstance(self.workers, int) and self.workers >= 1):
            raise ReproduceError(f"workers must be an int >= 1, got {self.workers!r}")

    @property
    def budget(self) -> Budget:
        return QUICK if self.quick else FULL
