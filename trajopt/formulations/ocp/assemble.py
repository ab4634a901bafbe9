"""The tail every transcription of the OCP shares, once its variables and rows are laid out:
the side constraints' rows, the objective at the quadrature points and its derivatives, and
the :class:`~trajopt.formulations.ocp.base.OCPProgramme` itself."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.ocp.base import (
    OCPProgramme,
    Scaling,
    effort,
    line_point,
    objective,
    plus,
)
from trajopt.formulations.ocp.derivatives import objective_derivatives
from trajopt.formulations.ocp.side import Flight, side_and_penalty
from trajopt.formulations.surrogates import SmoothObjective
from trajopt.model.scenario import Scenario
from trajopt.motion.vehicles import Vehicle
from trajopt.problem.constraints.base import Constraint

__all__ = ["assemble"]


def assemble(
    scenario: Scenario,
    T: float,
    smooth: SmoothObjective,
    veh: Vehicle,
    kind: str,
    h: float,
    n: int,
    substeps: int,
    end_at_rest: bool,
    constraints: tuple[Constraint, ...],
    *,
    sc: Scaling,
    x: ca.MX,
    p: ca.MX,
    g: ca.MX,
    equality: tuple[bool, ...],
    flight: Flight,
    z: ca.MX,
    times: NDArray[np.float64],
    weights: NDArray[np.float64],
    controls: ca.MX,
    defect: ca.MX,
    n_aux: int,
    n_weights: int,
    ix_state: NDArray[np.intp],
    ix_control: NDArray[np.intp],
    ix_aux: NDArray[np.intp],
    ix_mid: NDArray[np.intp] | None = None,
    ix_unused: NDArray[np.intp] | None = None,
) -> OCPProgramme:
    """The programme of one transcription.

    Parameters
    ----------
    scenario, T, smooth, veh, kind, h, n, substeps, end_at_rest, constraints
        The structure, as the builders take it (``n = T / h`` intervals).
    sc, x, p
        The scaling, the decision variables and the parameters (MX).
    g, equality
        The dynamics and limit rows, and which are equalities; the side constraints' rows
        are appended here.
    flight
        The flight the result returns (:data:`~trajopt.formulations.ocp.side.Flight`).
    z : MX (2 + n_aux, n_q)
        Each quadrature point's position [km] and auxiliaries, at ``times`` with ``weights``
        [s].
    controls
        The controls the effort term integrates.
    defect
        The dynamics' defects (for :attr:`OCPProgramme.defects`).
    ix_state, ix_control, ix_aux, ix_mid, ix_unused
        Where each block sits in ``x``.
    """
    x_line = line_point(scenario, veh, sc, T, n, int(x.numel()), ix_state)
    side, penalty = side_and_penalty(
        scenario, veh, kind, T, h, n, flight, smooth, constraints, x, p, x_line
    )
    if side is not None:
        g = ca.vertcat(g, side.g)
        equality = equality + (False,) * side.n
    f = objective(scenario, smooth.surrogate, z, weights, p, n)
    extra = plus(effort(veh, controls), penalty)
    derivs, f_cached, callbacks = objective_derivatives(
        scenario, smooth.surrogate, x, p, z, weights / (scenario.delta * scenario.n_ue), g, n,
        extra,
    )  # fmt: skip
    if side is not None:  # the side rows' MX graph is slow to evaluate: its expanded SX
        g = derivs["g"](x, p)
    extras: dict[str, Any] = {} if ix_unused is None else {"ix_unused": ix_unused}
    return OCPProgramme(
        scenario=scenario,
        vehicle=veh,
        kind=kind,
        objective_name=smooth.spec.name,
        T=float(T),
        h=float(h),
        n=n,
        substeps=substeps,
        end_at_rest=end_at_rest,
        scaling=sc,
        nlp={"x": x, "p": p, "f": f if extra is None else f + extra, "g": g},
        equality=equality,
        ix_state=ix_state,
        ix_control=ix_control,
        ix_mid=ix_mid,
        ix_aux=ix_aux,
        quad_times=times,
        quad_weights=weights,
        n_aux=n_aux,
        n_weights=n_weights,
        quad_positions=ca.Function("quad_positions", [x, p], [z[:2, :]]),
        defects=ca.Function("defects", [x, p], [defect]),
        f_fun=ca.Function("f", [x, p], [plus(f, penalty)]),
        derivatives=derivs,
        cached_nlp={"x": x, "p": p, "f": f_cached, "g": g},
        callbacks=callbacks,
        side=side,
        constraints=tuple(constraints),
        ranked=smooth.spec.ranked,
        penalised=smooth.energy_model is not None,
        flight=flight,
        **extras,
    )
