"""The robust designs shipped with auv-excite (profile JSON files), found through
``importlib.resources`` like the shipped vehicles, wherever the package is installed.

``python -c "from auv_excite.signals.designs import shipped_designs; print(shipped_designs())"``
prints ``['6dof-robust', 'sway-minimax', 'sway-optimal', 'sway-robust']``.
"""

from importlib import resources
from pathlib import Path

from auv_excite.core.errors import ProfileError

__all__ = ["shipped_designs", "shipped_design", "robust_design"]


def shipped_designs() -> list[str]:
    """Names of the shipped design profiles (file stems)."""
    return sorted(
        p.name.removesuffix(".json")
        for p in resources.files(__name__).iterdir()
        if p.name.endswith(".json")
    )


def shipped_design(name: str) -> Path:
    """Path of the shipped design ``name`` (``"sway-robust"``, ...).

    Raises
    ------
    ProfileError
        When there is no such design; the message lists those there are.
    """
    if name not in shipped_designs():
        raise ProfileError(f"no shipped design {name!r}; shipped: {', '.join(shipped_designs())}")
    return Path(str(resources.files(__name__) / f"{name}.json"))


def robust_design(model: str) -> Path | None:
    """The shipped robust design of ``model`` (``"sway"`` or ``"6dof"``), None if none.

    Examples
    --------
    >>> robust_design("sway").name
    'sway-robust.json'
    >>> robust_design("surge") is None
    True
    """
    name = f"{model}-robust"
    return shipped_design(name) if name in shipped_designs() else None
