"""The continuous NLPs of problem (3) by waypoints, and the registry of their transcriptions.

A transcription is chosen apart from the solver that runs it: ``"direct"`` (the waypoints
and the speed limit as inequalities, :mod:`trajopt.formulations.waypoints`) or
``"shooting"`` (the same programme stage by stage, :mod:`trajopt.formulations.shooting`).
Both share the smooth surrogates of :mod:`trajopt.formulations.surrogates`.
"""

from __future__ import annotations

from collections.abc import Callable

from trajopt.formulations.shooting import ShootingTranscription, shooting_transcription
from trajopt.formulations.surrogates import (
    ANTENNA_SURROGATES,
    CVAR_ALPHA,
    LINK_BUILDERS,
    LOS_DB_PER_NEPER,
    SOFT_AF_FORMS,
    SOFT_SHARES,
    SURROGATES,
    SYMBOLIC_BACKHAUL_LINKS,
    SYMBOLIC_UAV_LINKS,
    UAV_LINK_SURROGATES,
    LosSteps,
    StageFunctions,
    backhaul_log_power,
    dipole_gain_sx,
    los_steps,
    soft_los_probability,
    soft_uav_path_loss_db,
    stage_functions,
    surrogate_function,
    uav_log_power,
)
from trajopt.formulations.waypoints import (
    G_MARGIN,
    PARAM_NAMES,
    Transcription,
    line_waypoints,
    transcription,
)

__all__ = [
    "ANTENNA_SURROGATES",
    "CVAR_ALPHA",
    "G_MARGIN",
    "LINK_BUILDERS",
    "LOS_DB_PER_NEPER",
    "PARAM_NAMES",
    "SOFT_AF_FORMS",
    "SOFT_SHARES",
    "SURROGATES",
    "SYMBOLIC_BACKHAUL_LINKS",
    "SYMBOLIC_UAV_LINKS",
    "TRANSCRIPTIONS",
    "UAV_LINK_SURROGATES",
    "LosSteps",
    "ShootingTranscription",
    "StageFunctions",
    "Transcription",
    "backhaul_log_power",
    "dipole_gain_sx",
    "line_waypoints",
    "los_steps",
    "shooting_transcription",
    "soft_los_probability",
    "soft_uav_path_loss_db",
    "stage_functions",
    "surrogate_function",
    "transcription",
    "uav_log_power",
]

#: Transcriptions of the waypoint NLP, by the name given to ``transcription=``:
#: ``(scenario, n_steps, objective, kinematic) -> Transcription``, each cached per structure.
TRANSCRIPTIONS: dict[str, Callable[..., Transcription]] = {
    "direct": transcription,
    "shooting": shooting_transcription,
}
