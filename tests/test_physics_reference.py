"""Every option of the physics against ``values.json["network_results"]`` (the reference
network, 4 MBSs and 100 UEs): rates at three UAV positions and the DP optimum at T = 240 s."""

from __future__ import annotations

import numpy as np
import pytest
from problems import REFERENCE_CASES, reference_case_scenario, reference_values
from tolerances import TOL

import trajopt
from trajopt.model.channel import Channel, RelayChannel, channel_for

REL = TOL["reference_rel"]
CASES = sorted(reference_values()["network_results"])


def test_every_reference_case_is_mapped() -> None:
    assert set(CASES) == set(REFERENCE_CASES)


@pytest.mark.parametrize("case", CASES)
def test_rates_at_reference_positions(case: str) -> None:
    ref = reference_values()["network_results"][case]["rates_at_positions"]
    sc = reference_case_scenario(case)
    ch = channel_for(sc)
    assert type(ch) is (RelayChannel if sc.backhaul else Channel)
    rates = ch.rates(np.asarray(ref["positions"], dtype=float))
    np.testing.assert_allclose(rates.sum(axis=1), ref["sum_rate"], rtol=REL, atol=0)
    np.testing.assert_allclose(rates.min(axis=1), ref["min_rate"], rtol=REL, atol=0)
    np.testing.assert_allclose(np.log10(rates).sum(axis=1), ref["pf"], rtol=REL, atol=0)


@pytest.mark.parametrize(
    ("case", "objective"),
    [
        (c, k.removeprefix("dp_T240_"))
        for c in CASES
        for k in reference_values()["network_results"][c]
        if k.startswith("dp_T240_")
    ],
)
def test_dp_optimum(case: str, objective: str) -> None:
    ref = reference_values()["network_results"][case][f"dp_T240_{objective}"]
    res = trajopt.solve(reference_case_scenario(case), "dp", objective, 240.0)
    assert res.ok and res.evaluation is not None
    assert res.objective == pytest.approx(ref["objective"], rel=REL)
    assert res.evaluation.capacity == pytest.approx(ref["capacity"], rel=REL)
    assert res.evaluation.outage == pytest.approx(ref["outage"], rel=REL)
