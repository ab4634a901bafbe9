"""Every request is bounded before it runs, and bad numbers get a clear error.

One test per probe of the review: each request ran for minutes, ended in a raw error or
gave a wrong reason before; now it is refused before anything runs, with exit status 2 and
one line naming the option and what would fit, or it is a :class:`TrajoptError` naming the
argument.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from tolerances import same_bits

import trajopt
from trajopt.cli import commands as cli
from trajopt.util import limits
from trajopt.util.io import JSONInputError, loads_json


def _main(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _refused(*argv: str) -> str:
    """The one line of a request refused with exit status 2 (and no traceback)."""
    code, out, err = _main(*argv)
    assert code == 2 and "Traceback" not in out + err, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("trajopt: error: "), err
    return lines[0]


def _never(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("a refused request reached the solver")


def _reaches_the_solver(*argv: str) -> bool:
    """Whether the request passes every check (and so reaches :func:`_never`: exit 1)."""
    code, _, err = _main(*argv)
    return code == 1 and "reached the solver" in err


_LIMIT_ERRORS = (limits.MemoryLimitError, limits.TimeLimitError)


@pytest.fixture
def no_solving(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """Run in a scratch folder, and fail if anything is solved, compared or swept."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(limits.ENV_MAX_SECONDS, raising=False)
    monkeypatch.delenv(limits.ENV_MAX_MEMORY_GB, raising=False)
    for name in ("solve", "compare", "compare_networks"):
        monkeypatch.setattr(cli, name, _never)
    import trajopt.studies

    monkeypatch.setattr(trajopt.studies, "reproduce", _never)
    return tmp_path


@pytest.fixture(scope="module")
def sc() -> trajopt.Scenario:
    return trajopt.make_scenario(0)


def _bound(line: str, pattern: str) -> float:
    m = re.search(pattern, line)
    assert m is not None, line
    return float(m.group(1))


# ---------------------------------------------------------------------------- estimates
@pytest.mark.parametrize(
    ("flags", "shown", "pattern", "option", "beyond"),
    [
        (["--h", "0.001"], "240000 intervals", r"h >= ([\d.e+-]+) s", "h", lambda h: h * 0.99),
        (["--set", "substeps=100000"], "100000 RK4 substeps", r"substeps <= (\d+)", "substeps",
         lambda n: int(n) + 1),
    ],
)  # fmt: skip
def test_an_ocp_beyond_the_memory_limit_is_refused_naming_the_size_that_fits(
    flags: list[str], shown: str, pattern: str, option: str, beyond: Any,
    no_solving: Path, sc: trajopt.Scenario,
) -> None:  # fmt: skip
    line = _refused("solve", "--method", "ocp", *flags)
    assert shown in line and "TRAJOPT_MAX_MEMORY_GB" in line
    value = _bound(line, pattern)
    value = int(value) if option == "substeps" else value
    # the bound is the estimate's own: it fits, and just beyond it does not
    limits.check_request(sc, 240.0, "ocp", {option: value})
    with pytest.raises(_LIMIT_ERRORS):
        limits.check_request(sc, 240.0, "ocp", {option: beyond(value)})


def test_the_time_estimate_refuses_above_its_limit_and_names_what_fits(
    no_solving: Path, sc: trajopt.Scenario
) -> None:
    line = _refused("solve", "--method", "ocp", "--max-seconds", "1")
    assert "> limit 1 s" in line and "TRAJOPT_MAX_SECONDS" in line
    h = _bound(line, r"h >= ([\d.e+-]+) s")
    # the command's objective, pf (its stage in NumPy: the estimate knows it)
    assert limits.estimate_request(sc, 240.0, "ocp", {"h": h}, "pf").seconds <= 1.0
    assert limits.estimate_request(sc, 240.0, "ocp", {"h": h * 0.99}, "pf").seconds > 1.0
    with pytest.raises(limits.TimeLimitError, match="> limit 1 s"):
        trajopt.solve(sc, "ocp", max_seconds=1.0)
    assert issubclass(limits.TimeLimitError, trajopt.TrajoptError)


def test_the_time_estimate_grows_with_every_size_of_the_request(sc: trajopt.Scenario) -> None:
    def seconds(method: str, **options: Any) -> float:
        return limits.estimate_request(sc, 240.0, method, options).seconds

    assert seconds("ocp", h=1.0) > seconds("ocp") > seconds("ocp", h=4.0)
    assert seconds("ocp", substeps=10) > seconds("ocp", substeps=1)
    assert seconds("ocp", betas=[1.0] * 8) > seconds("ocp", betas=[1.0])
    assert seconds("dp", spacing=25.0) > seconds("dp") > seconds("dp", spacing=200.0)
    assert seconds("ipopt") > seconds("dp") and seconds("ipopt", max_iter=1) < seconds("ipopt")
    assert seconds("mip", time_limit=1e-3) < seconds("mip")
    assert seconds("sca", formulation="ocp") > seconds("sca")
    longer = limits.estimate_request(sc, 2400.0, "ipopt").seconds
    assert longer > seconds("ipopt")


def test_a_comparison_over_too_many_networks_is_refused_naming_the_networks_that_fit(
    no_solving: Path,
) -> None:
    line = _refused("compare", "--networks", "1000000", "--out", "o")
    n = int(_bound(line, r"--networks <= (\d+) fits"))
    assert line.startswith("trajopt: error: --networks 1000000:") and 1 <= n < 1_000_000
    # the count it names is the largest whose estimate fits the limit
    assert _main("compare", "--networks", str(n + 1), "--out", "o")[0] == 2
    assert _reaches_the_solver("compare", "--networks", str(n), "--out", "o")


def test_a_sweep_over_too_many_networks_is_refused_before_a_cluster_starts(
    no_solving: Path,
) -> None:
    line = _refused("reproduce", "--networks", "1000000", "--out", "r")
    n = int(_bound(line, r"--networks <= (\d+) fits"))
    assert f"on {os.cpu_count() or 1} worker(s)" in line
    assert _main("reproduce", "--networks", str(n + 1), "--out", "r")[0] == 2
    assert _reaches_the_solver("reproduce", "--networks", str(n), "--out", "r")


def test_workers_are_bounded_by_the_cores(no_solving: Path) -> None:
    cores = os.cpu_count() or 1
    line = _refused("reproduce", "--workers", "1000", "--out", "r")
    assert "--workers" in line and f"[1, {cores}]" in line and "os.cpu_count()" in line
    assert limits.check_workers(np.int64(cores)) == cores
    with pytest.raises(trajopt.TrajoptError, match=re.escape(f"[1, {cores}]")):
        limits.check_workers(cores + 1)
    assert _reaches_the_solver("reproduce", "--workers", str(cores), "--out", "r", "--quick")


def test_an_absurd_sample_interval_is_refused_before_solving(no_solving: Path) -> None:
    line = _refused("solve", "--sample-dt", "1e-9", "--out", "r.json")
    dt = _bound(line, r"--sample-dt >= ([\d.e+-]+) s fits")
    assert 1e-9 < dt < 1.0


# ---------------------------------------------------------------------------- typed options
@pytest.mark.parametrize(
    ("value", "refusal"),
    [
        (True, trajopt.TrajoptError),
        ("1", trajopt.TrajoptError),
        ("50", trajopt.TrajoptError),
        (np.int64(1), limits.MemoryLimitError),  # a 1 m grid: 1.44 M nodes
        (np.float32(1.0), limits.MemoryLimitError),
        (1.0, limits.MemoryLimitError),
    ],
)
def test_a_spacing_is_a_number_and_numpy_scalars_are_the_numbers_they_are(
    value: Any, refusal: type[Exception], sc: trajopt.Scenario
) -> None:
    with pytest.raises(refusal, match="spacing"):
        limits.check_request(sc, 240.0, "dp", {"spacing": value})
    with pytest.raises(refusal, match="spacing"):
        trajopt.solve(sc, "dp", spacing=value)


def test_numpy_scalar_options_give_the_same_bits_as_plain_numbers(sc: trajopt.Scenario) -> None:
    plain = trajopt.solve(sc, "dp", spacing=50.0)
    numpy = trajopt.solve(sc, "dp", spacing=np.float32(50.0))
    assert numpy.stats["grid_spacing_m"] == 50.0 and type(numpy.stats["grid_spacing_m"]) is float
    assert same_bits(plain.objective, numpy.objective)
    assert same_bits(plain.waypoints, numpy.waypoints)


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"h": True}, "h must be a number in (0, inf) s"),
        ({"h": "2"}, "h must be a number"),
        ({"substeps": 2.5}, "substeps must be a whole number in [1, 2147483647]"),
        ({"max_iter": 10**12}, "max_iter must be a whole number in [1, 2147483647]"),
        ({"betas": [1e300]}, "betas[0] must be a number in (0, 1000000] 1/dB"),
        ({"betas": [True, 1.0]}, "betas[0]"),
        ({"betas": "0.5"}, "betas must be a non-empty sequence"),
        ({"betas": []}, "betas must be a non-empty sequence"),
    ],
)
def test_size_like_options_are_checked_against_their_range(
    options: dict[str, Any], needle: str, sc: trajopt.Scenario
) -> None:
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.solve(sc, "ocp", **options)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_sharp_betas_leave_no_casadi_warnings(no_solving: Path, capfd: Any) -> None:
    line = _refused("solve", "--method", "ipopt", "--betas", "1e300")
    assert "--betas" in line and "(0, 1000000]" in line
    assert "CasADi" not in capfd.readouterr().err


def test_the_drawn_count_of_a_poisson_layout_holds_the_cap() -> None:
    # an expected million points (at the cap) draws 1,001,639 UEs with seed 0
    with pytest.raises(limits.MemoryLimitError, match="1001639 points, above the cap"):
        trajopt.make_scenario(0, "ppp", lambda_ue=1e6)
    with pytest.raises(limits.MemoryLimitError, match="ue asks for 1000001 points"):
        trajopt.Scenario(mbs=[[0.0, 0.0]], ue=np.zeros((limits.MAX_NETWORK_POINTS + 1, 2)))
    assert trajopt.make_scenario(0, "ppp", lambda_ue=50.0).n_ue >= 1  # below the cap: drawn


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"threads": 1_000_000}, "threads of HIGHS must be a whole number in [0, "),
        ({"threads": True}, "threads of HIGHS"),
        ({"mip_rel_gap": float("nan")}, "mip_rel_gap of HIGHS must be a number in [0, inf]"),
        ({"mip_rel_gap": "0.1"}, "mip_rel_gap of HIGHS"),
    ],
)
def test_highs_options_are_checked_against_its_documented_ranges(
    options: dict[str, Any], needle: str, sc: trajopt.Scenario
) -> None:
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.solve(sc, "mip", solver_options=options)
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.slow
def test_a_highs_thread_count_within_the_cores_is_taken() -> None:
    """In a fresh interpreter: HiGHS fixes its thread pool at its first solve in a process,
    so a later solve asking for another count fails there (a solver error, not a crash)."""
    code = (
        "import numpy as np, trajopt\n"
        "sc = trajopt.make_scenario(0)\n"
        "res = trajopt.solve(sc, 'mip', solver_options={'threads': np.int64(1)})\n"
        "print(res.ok, res.objective.hex(), trajopt.solve(sc, 'dp').objective.hex())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out[0] == "True" and out[1] == out[2]


def test_the_cli_refuses_a_million_highs_threads_in_one_line(
    no_solving: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cli, "solve", trajopt.solve)  # the backend's option check refuses
    line = _refused("solve", "--method", "mip", "--solver-option", "threads=1000000")
    assert "threads of HIGHS" in line and "os.cpu_count()" in line


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"ipopt.max_iter": -1}, "ipopt.max_iter of ipopt must be a whole number in [0, "),
        ({"ipopt.tol": float("nan")}, "ipopt.tol of ipopt must be a number in (0, inf)"),
        ({"ipopt.tol": 0.0}, "(IPOPT: 0 < tol)"),
        ({"ipopt.print_level": 13}, "print_level of ipopt must be a whole number in [0, 12]"),
        ({"ipopt.max_iter": True}, "ipopt.max_iter"),
    ],
)
def test_ipopt_options_are_checked_against_its_documented_ranges(
    options: dict[str, Any], needle: str, sc: trajopt.Scenario
) -> None:
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.solve(sc, "ipopt", solver_options=options)
    assert needle in str(err.value) and "\n" not in str(err.value)


# ---------------------------------------------------------------------------- bad numbers
def test_an_absurd_grid_spacing_is_a_memory_refusal_not_an_overflow(
    no_solving: Path, sc: trajopt.Scenario
) -> None:
    assert limits.grid_moves(1e302, 1.2e303) == math.inf  # counted in floats: no OverflowError
    path = no_solving / "s.json"
    path.write_text(json.dumps({**sc.to_dict(), "grid_spacing": 1e-300}))
    line = _refused("solve", str(path))
    assert "grid_spacing >=" in line and "OverflowError" not in line


def test_a_carrier_the_path_loss_cannot_compute_names_the_field(
    no_solving: Path, sc: trajopt.Scenario, capfd: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    bad = sc.replace(carrier_mhz=1e-100)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning on the way
        with pytest.raises(trajopt.ScenarioError, match=r"carrier_mhz = 1e-100 leaves the rates"):
            trajopt.rate_matrix(bad, [[0.0, 0.0]])
        with pytest.raises(trajopt.ScenarioError, match="carrier_mhz"):
            trajopt.solve(bad)
    path = no_solving / "s.json"
    path.write_text(json.dumps({**sc.to_dict(), "carrier_mhz": 1e-100}))
    monkeypatch.setattr(cli, "solve", trajopt.solve)
    line = _refused("solve", str(path))
    assert "carrier_mhz" in line and "not reachable" not in line
    assert "Warning" not in capfd.readouterr().err
    # a carrier far from the models' range, but one the laws compute, is still taken
    assert np.all(np.isfinite(trajopt.rate_matrix(sc.replace(carrier_mhz=1e-10), [[0, 0]])))


def test_the_culprit_is_the_field_that_breaks_the_budget_not_every_changed_one(
    sc: trajopt.Scenario,
) -> None:
    bad = sc.replace(carrier_mhz=1e-100, p_uav_dbm=20.0, h_uav=150.0)
    with pytest.raises(trajopt.ScenarioError) as err:
        trajopt.channel_for(bad)
    assert "carrier_mhz" in str(err.value) and "p_uav_dbm" not in str(err.value)


@pytest.mark.parametrize(
    ("positions", "needle"),
    [
        ([[np.nan, 0.0]], "positions[0] must be finite numbers"),
        ([[0.0, 0.0], [np.inf, 1.0]], "positions[1] must be finite numbers"),
        ("ab", "UAV positions must be a (P, 2) array of numbers"),
        ([[1.0, "a"]], "UAV positions must be a (P, 2) array of numbers"),
        ([[0.0, 0.0, 0.0]], "UAV positions must have shape (P, 2)"),
    ],
)
def test_rate_matrix_refuses_what_is_not_finite_positions(
    positions: Any, needle: str, sc: trajopt.Scenario
) -> None:
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.rate_matrix(sc, positions)
    assert needle in str(err.value)


@pytest.mark.parametrize(
    ("call", "needle"),
    [
        (lambda sc: trajopt.solve(None), "as its problem"),
        (lambda sc: trajopt.solve("scen.json"), "got str"),
        (lambda sc: trajopt.solve(sc, constraints=3), "constraints must be"),
        (lambda sc: trajopt.rate_matrix(None, [[0.0, 0.0]]), "scenario must be a Scenario"),
        (lambda sc: trajopt.channel_for(None), "scenario must be a Scenario"),
        (lambda sc: trajopt.rate_matrix([1], [[0.0, 0.0]]), "scenario must be a Scenario"),
        (lambda sc: trajopt.Channel(None), "scenario must be a Scenario"),
        (lambda sc: limits.check_request(None, 240.0), "scenario must be a Scenario"),
        (lambda sc: limits.check_request(sc, 240.0, "dp", 3), "options must be a mapping"),
    ],
)
def test_public_functions_turn_a_wrong_type_into_one_line_naming_the_argument(
    call: Any, needle: str, sc: trajopt.Scenario
) -> None:
    with pytest.raises(trajopt.TrajoptError) as err:
        call(sc)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_duplicate_keys_are_refused_naming_the_key(no_solving: Path) -> None:
    with pytest.raises(JSONInputError, match="gives the key 'h_uav' more than once"):
        loads_json('{"mbs": [[1, 1]], "ue": [[2, 2]], "h_uav": 100, "h_uav": 120}')
    with pytest.raises(JSONInputError, match="'c'"):
        loads_json('{"a": [{"c": 1, "c": 1}]}')
    assert loads_json('[{"c": 1}, {"c": 2}]') == [{"c": 1}, {"c": 2}]  # one key per object
    path = no_solving / "s.json"
    path.write_text('{"mbs": [[1, 1]], "ue": [[2, 2]], "h_uav": 100, "h_uav": 120}')
    assert "'h_uav'" in _refused("solve", str(path))


def test_no_folder_is_created_outside_the_current_tree_without_mkdir(
    no_solving: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cwd = no_solving / "here"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    outside = no_solving / "elsewhere" / "deeper" / "x.json"
    line = _refused("scenario", "--out", str(outside))
    assert "--mkdir" in line and not (no_solving / "elsewhere").exists()
    assert "--mkdir" in _refused("scenario", "--out", "/nonexistent/dir/x.json")
    assert not Path("/nonexistent").exists()
    assert _main("scenario", "--out", str(outside), "--mkdir")[0] == 0 and outside.exists()
    # inside the current tree, missing folders are created as before
    assert _main("scenario", "--out", "a/b/x.json")[0] == 0 and (cwd / "a/b/x.json").exists()
    # the output folder of compare is the one the user named: created if its parent exists
    assert "--mkdir" in _refused("compare", "--out", str(no_solving / "new" / "sub"))
    assert _reaches_the_solver("compare", "--out", str(no_solving / "new"))
    assert (no_solving / "new").is_dir()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["compare", "--methods", "dp,dp", "--out", "o"], "--methods names dp more than once"),
        (["compare", "--methods", "mip,dp,mip", "--out", "o"], "mip more than once"),
        (["reproduce", "--studies", "bezier,bezier"], "--studies names bezier more than once"),
    ],
)
def test_a_list_naming_a_row_twice_is_refused(
    argv: list[str], needle: str, no_solving: Path
) -> None:
    assert needle in _refused(*argv)
