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
    CVAR_ALPHA,
    LINK_BUILDERS,
    SURROGATES,
    StageFunctions,
    backhaul_log_power,
    dipole_gain_sx,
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
    "CVAR_ALPHA",
    "G_MARGIN",
    "LINK_BUILDERS",
    "PARAM_NAMES",
    "SURROGATES",
    "TRANSCRIPTIONS",
    "ShootingTranscription",
    "StageFunctions",
    "Transcription",
    "backhaul_log_power",
    "dipole_gain_sx",
    "line_waypoints",
    "shooting_transcription",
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
