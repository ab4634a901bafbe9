"""Failures and limits one can diagnose: the solver's own log on request, options passed
through to the backend, and a stage that stops at its iteration cap said in the message."""

from __future__ import annotations

import pytest
from problems import random_scenario

import trajopt
from trajopt.status import Status

T = 160.0


@pytest.fixture(scope="module")
def small() -> trajopt.Scenario:
    return random_scenario(5, n_mbs=2, n_ue=10)


def test_verbose_prints_ipopts_iteration_table(small, capfd: pytest.CaptureFixture[str]) -> None:
    trajopt.solve(small, "ipopt", "pf", T, betas=[4.0])
    quiet = capfd.readouterr().out
    trajopt.solve(small, "ipopt", "pf", T, betas=[4.0], verbose=True)
    loud = capfd.readouterr().out
    assert "iter" not in quiet and "objective" not in quiet
    assert "iter    objective" in loud and "EXIT" in loud


def test_solver_options_reach_the_backend(small) -> None:
    res = trajopt.solve(small, "ipopt", "pf", T, betas=[4.0], solver_options={"ipopt.max_iter": 1})
    stage = res.stats["stages"][0]
    assert stage["raw_status"] == "Maximum_Iterations_Exceeded" and stage["iterations"] == 1
    with pytest.raises(trajopt.TrajoptError, match="solver_options"):
        trajopt.solve(small, "ipopt", "pf", T, solver_options=[("ipopt.max_iter", 1)])


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"no_such_option": 1}, "Unknown option: no_such_option"),
        ({"ipopt.no_such_option": 1}, "No such IPOPT option: no_such_option"),
        ({"ipopt.acceptable_tol": -1.0}, "Invalid options"),
        ({"print_time": "maybe"}, "Illegal type for print_time"),
    ],
)
@pytest.mark.parametrize("method", ["ipopt", "ocp"])
def test_options_the_backend_refuses_are_bad_input(small, method, options, words) -> None:
    with pytest.raises(trajopt.TrajoptError, match="refused by ipopt") as err:
        trajopt.solve(small, method, "pf", T, solver_options=options)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_cli_refuses_a_bad_solver_option_in_one_line(capfd) -> None:
    from trajopt.cli import main

    assert main(["solve", "--method", "ocp", "--solver-option", "ipopt.tol=-1"]) == 2
    captured = capfd.readouterr()
    assert captured.err.strip().count("\n") == 0 and "ipopt.tol" in captured.err
    assert captured.out == ""  # IPOPT prints its own complaint from C: held back


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"no_such_option": 1}, "unrecognized solver setting 'no_such_option'"),
        ({"tol_gap_abs": "x"}, "Incorrect type for setting 'tol_gap_abs'"),
        ({"direct_solve_method": "nonsense"}, "direct_solve_method"),
        ({"max_iter": -3}, "out of range"),
    ],
)
@pytest.mark.parametrize("formulation", ["waypoints", "ocp"])
def test_options_the_conic_solver_refuses_are_bad_input(small, formulation, options, words) -> None:
    with pytest.raises(trajopt.TrajoptError, match="refused by CLARABEL") as err:
        trajopt.solve(small, "sca", "pf", T, formulation=formulation, solver_options=options)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_conic_options_it_takes_still_reach_the_solver(small) -> None:
    # a valid option that stops the solver is a status of the run, not bad input
    res = trajopt.solve(small, "sca", "pf", T, solver_options={"max_iter": 1})
    assert res.status is Status.SOLVER_ERROR and "user_limit" in res.message
    with pytest.raises(trajopt.TrajoptError, match="solver_options"):
        trajopt.solve(small, "sca", "pf", T, solver_options=[("max_iter", 1)])


def test_cli_refuses_a_bad_conic_option_in_one_line(capfd) -> None:
    from trajopt.cli import main

    assert main(["solve", "--method", "sca", "--solver-option", "no_such_option=1"]) == 2
    captured = capfd.readouterr()
    assert captured.err.strip().count("\n") == 0 and "no_such_option" in captured.err


def test_a_stage_at_its_cap_is_in_the_message(small) -> None:
    res = trajopt.solve(small, "ipopt", "pf", T, betas=[0.5, 4.0], max_iter=2)
    assert res.stats["stages_at_cap"], res.stats["stages"]
    assert "iteration cap" in res.message and "max_iter = 2" in res.message
    if res.stats["best_stage"] in res.stats["stages_at_cap"]:
        assert res.status is Status.USER_LIMIT


def test_no_message_when_every_stage_converged(small) -> None:
    res = trajopt.solve(small, "ipopt", "pf", T)
    assert res.status is Status.OPTIMAL
    assert "stages_at_cap" not in res.stats and res.message == ""


def test_ctrl_c_during_ipopt_reaches_the_caller(capsys: pytest.CaptureFixture[str]) -> None:
    """CasADi turns an exception raised in a solve into a failed stage and returns; Ctrl-C
    must still stop the whole run (the CLI then exits 130, saying so in one line of its own:
    CasADi's warning about the interrupt it caught is not printed)."""
    import os
    import signal
    import threading

    sc = trajopt.make_scenario(seed=0).replace(uav_link="mixture", antenna="dipole")
    trajopt.solve(sc, "dp")  # imports and the channel out of the way: the run below is IPOPT
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            trajopt.solve(sc, "ipopt", "pf", 240.0, betas=[0.5, 1, 2, 4, 8, 16, 32], max_iter=500)
    finally:
        timer.cancel()
    assert "WARNING(" not in capsys.readouterr().err
