"""auv-excite: robust input design and identification of AUV hydrodynamics.

The entry points a Python user needs, importable from the package itself (each is loaded
on first use, so ``import auv_excite`` costs no JAX start-up); every one has an example in
its docstring, run by ``python -m pytest tests/test_api.py``:

========================  ==================================================================
``load_vehicle``          a vehicle parameter file (shipped name or TOML path)
``build_model``           the sway or 6-DOF model ``f(x, u, θ)``, ``g(x, u, θ)``
``simulate``              RK4 trajectories of a model, batched over inputs and parameters
``load_profile``          an input profile (JSON) as the designer writes it
``robust_design``         the shipped robust design of a model (a profile path)
``analyse``               Fisher information, CRLB and criteria of an input
``DesignProblem``,        a robust APRBS design by constraint-robust PSO
``design_input``          (``auv_excite.design.problem.design``; the submodule holds the name)
``estimate``              output-error fit of measured outputs, with CRLB
``MonteCarloConfig``,     Monte Carlo of noise and estimation
``monte_carlo``
``TrialSpec``,            a trial: player, simulated AUV and identifier as processes
``launch_trial``
``read_log``,             a trial's MCAP log, and the estimate from it alone
``replay_log``
========================  ==================================================================

``python -c "import auv_excite; print(auv_excite.__version__)"`` prints the installed
version (``auv-excite --version`` too).
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("auv-excite")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"

#: Where each entry point lives: module relative to the package, or (module, name there).
_ENTRY_POINTS = {
    "load_vehicle": ".models.vehicle",
    "build_model": ".models",
    "simulate": ".models.simulation",
    "load_profile": ".signals.profiles",
    "robust_design": ".signals.designs",
    "analyse": ".design.information",
    "DesignProblem": ".design.problem",
    "design_input": (".design.problem", "design"),
    "estimate": ".identification.estimation",
    "MonteCarloConfig": ".identification.evaluation",
    "monte_carlo": ".identification.evaluation",
    "TrialSpec": ".middleware.trial",
    "launch_trial": ".middleware.trial",
    "read_log": ".middleware.recording",
    "replay_log": ".middleware.replay",
}

__all__ = ["__version__", *_ENTRY_POINTS]


def __getattr__(name: str):
    """Load an entry point on first use (PEP 562)."""
    where = _ENTRY_POINTS.get(name)
    if where is None:
        raise AttributeError(f"module 'auv_excite' has no attribute {name!r}")
    module, attr = (where, name) if isinstance(where, str) else where
    value = getattr(import_module(module, __name__), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_ENTRY_POINTS))
