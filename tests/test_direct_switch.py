"""The direct backends' one switch, ``TRAJOPT_DIRECT_BACKENDS`` (in ``cvxpy_compiled``).

Read from the environment at import: switched off, the SCA (the waypoint and the OCP
formulations) and the MIP build no direct object and solve every problem through CVXPY's
own parametrised path (``problem.solve`` on the DPP problem built once), with the same
statuses, iterations, objectives and waypoints, bit for bit, as the direct Clarabel and
HiGHS paths give (the tolerance of ``test_clarabel_direct`` and ``test_highs_direct``).
The same holds, switched on, under a CVXPY version the backends were not written for
(:data:`~trajopt.solvers.cvxpy_compiled.SUPPORTED_CVXPY`): they refuse and CVXPY solves.
Each run is a fresh interpreter with only the environment variable set (or the version
gate moved), so that what is tested is the switch as a user sets it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import pytest
from problems import REPO_ROOT
from tolerances import same_bits

from trajopt.solvers import cvxpy_compiled
from trajopt.solvers.cvxpy_compiled import ENV_SWITCH

#: Run in the child: count the direct objects built, the direct solves and CVXPY's
#: ``problem.solve`` calls of each method, and print the results as JSON (floats as
#: ``repr``, which round-trips exactly).
_CHILD = r"""
import json
import cvxpy as cp
import trajopt
from trajopt.solvers import clarabel_direct as cd, cvxpy_compiled, highs_direct as hd

counts = {}

def counting(cls, name, key, none_counts=False):
    inner = getattr(cls, name)
    def wrapped(*args, **kwargs):
        out = inner(*args, **kwargs)
        if out is not None or none_counts:
            counts[key] = counts.get(key, 0) + 1
        return out
    setattr(cls, name, wrapped)

counting(cd.ClarabelDirect, "__init__", "built", none_counts=True)
counting(hd.HighsDirect, "__init__", "built", none_counts=True)
counting(cd.ClarabelDirect, "solve", "direct")
counting(hd.HighsDirect, "backend_solve", "direct")
counting(cp.Problem, "solve", "cvxpy", none_counts=True)

def run(*args, **kwargs):
    counts.clear()
    res = trajopt.solve(*args, **kwargs)
    return {"status": str(res.status), "iterations": res.iterations,
            "objective": res.objective, "waypoints": res.waypoints.tolist(),
            "calls": dict(counts)}

sc = trajopt.make_scenario(0, "fixed", n_mbs=4, n_ue=100)
out = {"enabled": cvxpy_compiled.ENABLED}
out["sca"] = run(sc, "sca", "pf", 240.0)
out["sca-ocp"] = run(sc, "sca", "pf", 240.0, formulation="ocp", h=4.0, max_iter=4)
run(sc, "mip", "pf", 240.0)  # a MIP problem's first solve is always CVXPY's
out["mip"] = run(sc, "mip", "pf", 240.0)
print(json.dumps(out))
"""


#: Put before the child's code: a CVXPY version the direct backends were not written for.
_OTHER_VERSION = (
    "from trajopt.solvers import cvxpy_compiled\ncvxpy_compiled.SUPPORTED_CVXPY = ('0.0.',)\n"
)
#: Whether the direct backends apply to the installed CVXPY (else "on" is "off" too).
APPLY = cvxpy_compiled.version_supported()
METHODS = ("sca", "sca-ocp", "mip")


def _start(switch: str | None, prelude: str = "") -> subprocess.Popen[str]:
    """The child, with ``TRAJOPT_DIRECT_BACKENDS`` set to ``switch`` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != ENV_SWITCH}
    if switch is not None:
        env[ENV_SWITCH] = switch
    return subprocess.Popen(
        [sys.executable, "-c", prelude + _CHILD], cwd=REPO_ROOT, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _report(child: subprocess.Popen[str]) -> dict[str, Any]:
    out, err = child.communicate()
    assert child.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, Any]]:
    """The child's report with the switch on (unset: the default), off (``0``), and on
    under a CVXPY version the backends were not written for; the three side by side."""
    children = {"on": _start(None), "off": _start("0"), "other": _start(None, _OTHER_VERSION)}
    return {name: _report(child) for name, child in children.items()}


@pytest.mark.slow
def test_default_is_on_and_zero_is_off(runs: dict[str, dict]) -> None:
    assert runs["on"]["enabled"] is True and runs["off"]["enabled"] is False


def _cvxpy_only(calls: dict[str, int]) -> bool:
    """No direct object built, no direct solve, some solve of CVXPY's."""
    return "built" not in calls and "direct" not in calls and calls.get("cvxpy", 0) > 0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.slow
def test_switched_off_the_method_takes_cvxpys_path(runs: dict[str, dict], method: str) -> None:
    """Off, or on under another CVXPY: no direct object, no direct solve, every solve
    CVXPY's; on (the default, CVXPY as written for), the same solves all direct (the MIP's
    problems after their first solve, in an earlier run)."""
    on, off, other = (runs[k][method]["calls"] for k in ("on", "off", "other"))
    assert _cvxpy_only(off) and _cvxpy_only(other) and other == off
    if APPLY:
        assert on["built"] >= 1 and "cvxpy" not in on
        assert on["direct"] == off["cvxpy"], "the same number of solves"
    else:
        assert on == off


def test_the_path_check_can_fail() -> None:
    assert not _cvxpy_only({"built": 1, "direct": 3}) and not _cvxpy_only({"built": 1})
    assert not _cvxpy_only({"direct": 2, "cvxpy": 1}) and _cvxpy_only({"cvxpy": 4})


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("variant", ["on", "other"])
@pytest.mark.slow
def test_switched_off_the_results_are_the_same(
    runs: dict[str, dict], method: str, variant: str
) -> None:
    """The same statuses, iterations, objectives and waypoints, bit for bit."""
    mine, off = runs[variant][method], runs["off"][method]
    assert (mine["status"], mine["iterations"]) == (off["status"], off["iterations"])
    assert mine["status"] == ("user_limit" if method == "sca-ocp" else "optimal")  # max_iter
    assert repr(mine["objective"]) == repr(off["objective"])
    assert same_bits(mine["waypoints"], off["waypoints"])


@pytest.mark.parametrize(
    ("value", "expected"),
    [("0", False), (" Off ", False), ("no", False), ("1", True)],
)
@pytest.mark.slow
def test_env_values(value: str, expected: bool) -> None:
    code = "from trajopt.solvers import cvxpy_compiled as c; print(c.ENABLED)"
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, env={**os.environ, ENV_SWITCH: value},
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert run.stdout.strip() == str(expected)
