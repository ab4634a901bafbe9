"""The registry of the waypoint NLP's transcriptions, chosen apart from the solver that runs
them: ``"direct"`` (the waypoints and the speed limit as inequalities,
:mod:`trajopt.formulations.waypoints`) or ``"shooting"`` (the same programme stage by stage,
:mod:`trajopt.formulations.shooting`). Both share the smooth surrogates of
:mod:`trajopt.formulations.surrogates`.
"""

from __future__ import annotations

from collections.abc import Callable

from trajopt.formulations.shooting import shooting_transcription
from trajopt.formulations.waypoints import Transcription, transcription

__all__ = ["TRANSCRIPTIONS"]

#: Transcriptions of the waypoint NLP, by the name given to ``transcription=``:
#: ``(scenario, n_steps, objective, kinematic) -> Transcription``, each cached per structure.
TRANSCRIPTIONS: dict[str, Callable[..., Transcription]] = {
    "direct": transcription,
    "shooting": shooting_transcription,
}
