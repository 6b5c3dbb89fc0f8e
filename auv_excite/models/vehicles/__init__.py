"""Vehicle parameter files shipped with auv-excite (data, with units and sources)."""

from importlib import resources

__all__ = ["shipped_vehicles", "shipped_path"]


def shipped_vehicles() -> list[str]:
    """Names of the vehicle files shipped with the package."""
    return sorted(
        p.name.removesuffix(".toml")
        for p in resources.files(__name__).iterdir()
        if p.name.endswith(".toml")
    )


def shipped_path(name: str):
    """Path (a Traversable) of the shipped vehicle file ``name``."""
    return resources.files(__name__) / f"{name}.toml"
