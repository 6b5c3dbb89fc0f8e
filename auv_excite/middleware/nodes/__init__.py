"""The typed ``run()`` of each node; the programs in ``nodes/`` and ``auv-excite node``
only parse arguments, build a config and call one of these."""

from auv_excite.middleware.nodes.common import NodeExit
from auv_excite.middleware.nodes.identifier import (
    IdentifierConfig,
    IdentifierSummary,
    run_identifier,
)
from auv_excite.middleware.nodes.player import (
    PlayerConfig,
    PlayerSummary,
    PlayPlan,
    plan_from_profile,
    run_player,
)
from auv_excite.middleware.nodes.ros2_bridge import BridgeConfig, BridgeSummary, run_bridge
from auv_excite.middleware.nodes.sim import SimConfig, SimSummary, run_sim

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
    "BridgeConfig",
    "BridgeSummary",
    "run_bridge",
    "SimConfig",
    "SimSummary",
    "run_sim",
]
