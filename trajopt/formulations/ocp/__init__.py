"""Problem (3) as a continuous-time optimal control problem, transcribed for an NLP solver.

:data:`OCP_TRANSCRIPTIONS` holds the transcriptions (chosen apart from the NLP solver):
``"trapezoidal"`` and ``"hermite-simpson"`` collocation
(:mod:`~trajopt.formulations.ocp.collocation`) and ``"multiple-shooting"`` with RK4
(:mod:`~trajopt.formulations.ocp.multiple_shooting`). :func:`build` returns the cached
:class:`~trajopt.formulations.ocp.base.OCPProgramme` of one structure, whose ``nlp`` holds
the symbolic CasADi expressions (``print(build(...).nlp["g"])``). See ``docs/ocp.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.ocp.base import (
    KM,
    PARAM_NAMES,
    OCPProgramme,
    check_grid,
    control_step,
)
from trajopt.formulations.ocp.collocation import build_collocation
from trajopt.formulations.ocp.multiple_shooting import build_shooting, default_substeps
from trajopt.formulations.surrogates import SmoothObjective, smooth_objective
from trajopt.model.scenario import Scenario
from trajopt.motion.vehicles import get_vehicle
from trajopt.problem.constraints.base import Constraint
from trajopt.problem.objectives import Objective
from trajopt.util.caches import cached

__all__ = [
    "DEFAULT_TRANSCRIPTION",
    "KM",
    "OCP_TRANSCRIPTIONS",
    "PARAM_NAMES",
    "OCPProgramme",
    "build",
    "check_grid",
    "control_step",
    "default_substeps",
]

#: OCP transcriptions by the name given to ``transcription=``:
#: ``(scenario, T, smooth objective, vehicle, kind, h, end_at_rest, substeps, constraints)
#: -> OCPProgramme``.
OCP_TRANSCRIPTIONS: dict[str, Callable[..., OCPProgramme]] = {
    "trapezoidal": build_collocation,
    "hermite-simpson": build_collocation,
    "multiple-shooting": build_shooting,
}
#: The default: an exact flight of its controls for both vehicles (the integrated state),
#: every limit kept between the nodes, Simpson's rule on the flown midpoints; in
#: ``benchmarks/bench_ocp.py`` (paper + 30 networks) the largest median gain of the three
#: for about 1.3x trapezoidal collocation's time (``docs/ocp.md``).
DEFAULT_TRANSCRIPTION = "multiple-shooting"


def build(
    scenario: Scenario,
    T: float,
    objective: str | Objective | SmoothObjective = "pf",
    vehicle: str = "double-integrator",
    transcription: str = DEFAULT_TRANSCRIPTION,
    h: float = 2.0,
    end_at_rest: bool = False,
    substeps: int | None = None,
    constraints: Sequence[Constraint] = (),
) -> OCPProgramme:
    """The cached programme of one structure (built once, solved many times), on the
    control step :func:`~trajopt.formulations.ocp.base.control_step` of ``h`` (``h`` when it
    divides ``T``, else ``T / ceil(T / h)``): the objective's smooth form
    (:func:`~trajopt.formulations.surrogates.smooth_objective`; its weights and an energy
    penalty's ``lambda`` are parameters) and the side constraints' rows
    (:mod:`~trajopt.formulations.ocp.side`).

    Raises
    ------
    TrajoptError
        For an unknown vehicle or transcription, an ``h`` that is not a positive number,
        an objective or a constraint with no smooth form.
    """
    builder = lookup(OCP_TRANSCRIPTIONS, transcription, "OCP transcription")
    veh = get_vehicle(vehicle)
    h = control_step(float(T), h)  # h itself when it divides T
    if substeps is not None and transcription != "multiple-shooting":
        raise TrajoptError("substeps is an option of the multiple-shooting transcription only")
    del builder
    smooth = smooth_objective(objective)
    return _cached(scenario, float(T), smooth, veh.name, transcription, float(h),
                   bool(end_at_rest), substeps, tuple(constraints))  # fmt: skip


@cached(32, "OCP programmes in use: a few networks x transcriptions x vehicles")
def _cached(
    sc: Scenario,
    T: float,
    smooth: SmoothObjective,
    vehicle: str,
    transcription: str,
    h: float,
    end_at_rest: bool,
    substeps: int | None,
    constraints: tuple[Constraint, ...],
) -> OCPProgramme:
    builder = OCP_TRANSCRIPTIONS[transcription]
    return builder(sc, T, smooth, get_vehicle(vehicle), transcription, h, end_at_rest, substeps,
                   constraints)  # fmt: skip
