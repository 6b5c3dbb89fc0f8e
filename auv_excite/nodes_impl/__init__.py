"""The typed ``run()`` of each node; the programs in ``nodes/`` and ``auv-excite node``
only parse arguments, build a config and call one of these."""

from .common import NodeExit
from .identifier import IdentifierConfig, IdentifierSummary, run_identifier
from .player import PlayerConfig, PlayerSummary, PlayPlan, plan_from_profile, run_player
from .sim import SimConfig, SimSummary, run_sim

__all__ = [
    "NodeExit",
    "IdentifierConfig",
    "IdentifierSummary",
    "run_identifier",
    "PlayerConfig",
    "PlayerSummary",
    "PlayPlan",
    "plan_from_profile",
    "run_player",
    "SimConfig",
    "SimSummary",
    "run_sim",
]
