"""The studies certified: the ``bound`` extra row (the upper bound on the optimum, as a sweep
task) and the report's certified gap of every method against it."""

from __future__ import annotations

from pathlib import Path

import pytest

import trajopt
from trajopt.studies import cache, tasks
from trajopt.studies import definitions as defs
from trajopt.studies import engine as eng
from trajopt.studies import report as rep

SPEC = {"method": defs.BOUND_ROW, "objective": "sum", "layout": "fixed", "n_mbs": 2,
        "n_ue": 8, "T": 160.0, "seed": 4, "scenario": {}}  # fmt: skip


@pytest.mark.slow
def test_a_bound_task_is_the_upper_bound_of_its_problem() -> None:
    row = tasks.run_task(SPEC)
    assert row["ok"] and row["status"] == "optimal" and row["waypoints"] is None
    sc = trajopt.make_scenario(4, "fixed", n_mbs=2, n_ue=8)
    ub = trajopt.upper_bound(sc, "sum", 160.0, **defs.STUDY_BOUND_SETTINGS)
    assert row["objective"] == ub.value
    dp = trajopt.solve(sc, "dp", "sum", 160.0)
    assert row["objective"] >= dp.objective
    assert tasks.row_misfit(row, SPEC, cache.code_version()) is None
    # a bound row is one with ok and no trajectory; a DP row without one does not fit
    dp_spec = {**SPEC, "method": "dp"}
    assert tasks.row_misfit({**row, "spec": dp_spec}, dp_spec, cache.code_version())


def test_the_bound_is_an_extra_method_planned_to_run(tmp_path: Path) -> None:
    assert defs.BOUND_ROW not in defs.EXTRA_METHODS  # asked for: trajopt reproduce --bound
    config = eng.SweepConfig(studies=("schedulers",), networks=1, n_ue=10, t_grid=(80.0, 240.0),
                             extra_methods=(defs.BOUND_ROW,))  # fmt: skip
    planned = eng._plan(eng.build_tasks(config), tmp_path, cache.code_version())
    bounds = [s for _, s in planned.pending if s["method"] == defs.BOUND_ROW]
    assert len(bounds) == 3 and not planned.unavailable  # one per scheduler, T = 240 s


def _rows(config: eng.SweepConfig, value: dict[str, float]) -> list[dict]:
    """Rows of ``config``'s tasks without solving: ``objective = value[method] - seed``."""
    rows = []
    for t in eng.build_tasks(config):
        j = value[t.method] - t.seed
        rows.append({**{c: None for c in eng.COLUMNS}, **t.labels, "status": "optimal",
                     "ok": True, "objective": j, "capacity": 0.1, "outage": 0.2, "error": "",
                     "key": "k", "waypoints": None})  # fmt: skip
    rows.sort(key=eng.sort_key)
    return rows


@pytest.mark.slow
def test_the_report_gives_every_methods_certified_gap(tmp_path: Path) -> None:
    config = eng.SweepConfig(studies=("pathloss",), networks=3, n_ue=10, t_grid=(80.0, 240.0),
                             extra_methods=("dp", defs.BOUND_ROW))  # fmt: skip
    value = {"dp": -100.0, "dp+bezier": -101.0, defs.BOUND_ROW: -99.0}
    rows = _rows(config, value)
    rep.write_report(eng.SweepResult(rows, config, len(rows), len(rows), 0, 0), tmp_path)
    text = (tmp_path / "report.md").read_text()
    study = defs.get_study("pathloss")
    own = study.variants[0].method
    for v in (v for v in study.variants if v.extra):
        line = next(x for x in text.splitlines()
                    if x.startswith(f"- Certified gap (UB - J) / |J| to the upper bound on the "
                                    f"optimum, {v.label} "))  # fmt: skip
        for m in dict.fromkeys([own, "dp"]):
            gaps = [1.0 / abs(value[m] - s) * (value[defs.BOUND_ROW] - value[m]) for s in range(3)]
            ci = rep.mean_ci(gaps)
            assert f"`{m}` {ci.fmt('.3%')}, worst {max(gaps):.3%} (3)" in line
    # the bound is no method: no capacity column of its own
    assert f"| {defs.BOUND_ROW} |" not in text and f"`{defs.BOUND_ROW}` vs" not in text


@pytest.mark.parametrize("objective", ["pf", "p5"])
def test_a_bound_row_holds_over_the_dp_rows_of_its_network(objective: str) -> None:
    spec = {**SPEC, "objective": objective}
    ub = tasks.run_task(spec)["objective"]
    dp = tasks.run_task({**spec, "method": "dp"})
    assert dp["ok"] and ub >= dp["objective"]


def test_reproduce_bound_adds_the_bound_to_the_extra_methods(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import types

    import trajopt.studies
    from trajopt.cli import main

    seen = []

    def fake(config, out, **kw):  # the sweep itself is tested elsewhere
        seen.append(config)
        res = types.SimpleNamespace(rows=[], n_tasks=0, n_unique=0, n_cached=0, n_submitted=0,
                                    n_workers=1, elapsed_s=0.0, n_recomputed=0)  # fmt: skip
        return res, []

    monkeypatch.setattr(trajopt.studies, "reproduce", fake)
    for flags, want in (([], defs.EXTRA_METHODS), (["--bound"], (*defs.EXTRA_METHODS,
                                                                 defs.BOUND_ROW))):  # fmt: skip
        out = tmp_path / f"r{len(seen)}"
        assert main(["reproduce", "--quick", "--studies", "bezier", *flags, "--out", str(out)]) == 0
        assert seen[-1].extra_methods == want
    capsys.readouterr()
