"""Reliability of input handling: hostile files and options, exit codes, limits, output.

The property tests drive :func:`trajopt.cli.main` in-process with generated scenario
files and command-line options: whatever the input, the command either refuses it
(exit 2, exactly one line on stderr) or solves it (exit 0, a finite objective). The unit
tests pin each refusal, the exit codes of an interrupt, of running out of memory and of
an internal error, the file permissions and the progress lines.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.cli import args as cli_args
from trajopt.cli import commands as cli
from trajopt.compare import comparison as cmp
from trajopt.model.channel import channel_for
from trajopt.problem.objectives import get_objective
from trajopt.util import limits
from trajopt.util.io import save_figure_atomic, write_json_atomic, write_progress, write_text_atomic

rate_map_module = importlib.import_module("trajopt.problem.rate_map")

# A small memory limit keeps every generated request that is accepted fast to solve.
_SMALL_LIMIT = ["--max-memory-gb", "0.05"]
# max_examples: the active profile's (100 by default); a longer search loads a profile
# with more before this module is imported.
_SETTINGS = settings(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _main(*argv: str) -> tuple[int, str, str]:
    """Run the CLI in-process; return (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(list(argv))
        except SystemExit as exc:  # main must not exit itself; record it if it does
            code = -1000 - (exc.code if isinstance(exc.code, int) else 0)
    return code, out.getvalue(), err.getvalue()


def _refused_or_answered(code: int, out: str, err: str) -> None:
    """The property: a one-line refusal with status 2, or a finite answer with status 0."""
    assert "Traceback" not in out + err
    event(f"exit {code}")
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith("trajopt: error: ")
        return
    assert code == 0, (code, err)
    m = re.search(r"^objective\s+\w+ = (\S+)$", out, re.MULTILINE)
    assert m is not None, out
    assert math.isfinite(float(m.group(1))), out


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# ---------------------------------------------------------------------------- properties
_json_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-200.0, max_value=1200.0),
    st.text(max_size=5),
)
_json_value = st.recursive(
    _json_leaf,
    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=4), c),
    max_leaves=6,
)
_coord = st.one_of(st.floats(min_value=0.0, max_value=1000.0), st.integers(0, 1000), _json_leaf)
_pair = st.one_of(st.lists(_coord, min_size=2, max_size=2), _json_value)
_good_pair = st.lists(st.floats(min_value=0.0, max_value=1000.0), min_size=2, max_size=2)
_points = st.one_of(
    st.lists(_good_pair, min_size=1, max_size=6),
    st.lists(_pair, min_size=0, max_size=6),
    _json_value,
)
_plausible = st.one_of(
    _json_value, st.floats(min_value=1.0, max_value=200.0), st.sampled_from(["fspl", "mixture"])
)
_fields = st.sampled_from(
    ["p_mbs_dbm", "h_uav", "v_max", "delta", "grid_spacing", "uav_link", "backhaul",
     "ue_square", "start", "destination", "shadowing_seed", "no_such_field"]
)  # fmt: skip
_scenario = st.fixed_dictionaries(
    {"mbs": _points, "ue": _points},
    optional={"extra": st.dictionaries(_fields, _plausible, max_size=2)},
)


@_SETTINGS
@given(data=_scenario, T=st.sampled_from(["80", "160", "240", "41", "244", "1e9"]))
def test_any_scenario_file_is_refused_in_one_line_or_solved(data: dict[str, Any], T: str) -> None:
    doc = {"mbs": data["mbs"], "ue": data["ue"], **data.get("extra", {})}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.json"
        path.write_text(json.dumps(doc, allow_nan=True))
        _refused_or_answered(*_main("solve", str(path), "--T", T, *_SMALL_LIMIT))


@_SETTINGS
@given(raw=st.binary(max_size=200))
def test_any_bytes_as_a_scenario_file_are_refused_in_one_line(raw: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.json"
        path.write_bytes(raw)
        code, out, err = _main("solve", str(path))
    assert code == 2 and "Traceback" not in out + err
    assert _one_line(err).startswith("trajopt: error: ")


_word = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=8
)
_number_text = st.one_of(
    st.sampled_from(["80", "160", "240", "248", "0", "-8", "nan", "inf", "1e999", "1" * 500]),
    st.floats(allow_nan=True).map(repr),
    _word,
)
_SET_VALUES = ["50", "100", "200", "0", "-1", "abc", "true", "null", "1e400", "0.001", "[1]",
               '{"a": 1}', "[" * 200, "9" * 300]  # fmt: skip
_option = st.one_of(
    st.tuples(st.just("--T"), _number_text),
    st.tuples(st.just("--seed"), st.one_of(st.integers(-5, 10**30).map(str), _word)),
    st.tuples(st.just("--objective"), st.sampled_from(["pf", "sum", "p5", "max", ""])),
    st.tuples(st.just("--uav-link"), st.sampled_from(["hata", "fspl", "mixture", "x"])),
    st.tuples(st.just("--antenna"), st.sampled_from(["omni", "dipole", "yagi"])),
    st.tuples(st.just("--smooth"), st.sampled_from(["bezier", "spline"])),
    st.tuples(
        st.just("--set"),
        st.tuples(
            st.sampled_from(["spacing", "bogus", "", "spacing=="]),
            st.one_of(
                st.sampled_from(
                    [
                        "50",
                        "100",
                        "200",
                        "0",
                        "-1",
                        "abc",
                        "true",
                        "null",
                        "1e400",
                        "0.001",
                        "[1]",
                        '{"a": 1}',
                        "[" * 200,
                        "9" * 300,
                    ]
                ),
                _word,
            ),
        ).map(lambda kv: f"{kv[0]}={kv[1]}"),
    ),
    st.tuples(st.sampled_from(["--backhaul", "--kinematic", "--bogus-flag"])),
    st.tuples(st.just("--shadowing-seed"), st.sampled_from(["1", "-1", "x"])),
)


@_SETTINGS
@given(options=st.lists(_option, max_size=4))
def test_any_solve_options_are_refused_in_one_line_or_solved(
    options: list[tuple[str, ...]],
) -> None:
    argv = ["solve", *[a for opt in options for a in opt], *_SMALL_LIMIT]
    _refused_or_answered(*_main(*argv))


_scenario_option = st.one_of(
    st.tuples(st.just("--layout"), st.sampled_from(["fixed", "ppp", "grid"])),
    st.tuples(
        st.sampled_from(["--n-mbs", "--n-ue"]),
        st.sampled_from(["1", "3", "0", "-1", "1.5", "x", "1000001", "10000000000"]),
    ),
    st.tuples(
        st.sampled_from(["--lambda-mbs", "--lambda-ue"]),
        st.sampled_from(["4", "0.5", "0", "-1", "nan", "inf", "1e7", "1e9", "1e400", "x"]),
    ),
    st.tuples(st.just("--seed"), st.sampled_from(["0", "7", "-1", "1e3", "9" * 40])),
)


@_SETTINGS
@given(options=st.lists(_scenario_option, max_size=4))
def test_any_scenario_options_are_refused_in_one_line_or_written(
    options: list[tuple[str, ...]],
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "s.json"
        code, stdout, err = _main("scenario", *[a for o in options for a in o], "--out", str(out))
        assert "Traceback" not in stdout + err
        event(f"exit {code}")
        if code == 2:
            assert _one_line(err).startswith("trajopt: error: ") and not out.exists()
        else:
            assert code == 0 and trajopt.Scenario.from_json(out).n_ue >= 1


# ---------------------------------------------------------------------------- memory
def _never(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("a refused request reached the solver")


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["scenario", "--layout", "ppp", "--lambda-ue", "1e9", "--out", "x.json"], "lambda_ue"),
        (["scenario", "--n-ue", "10000000000", "--out", "x.json"], "n_ue"),
        (["solve", "--T", "1000000", "--max-memory-gb", "1"], "limit 1 GiB"),
        (["solve", "--T", "1000000000"], "request needs about"),
        (["solve", "--set", "spacing=1"], "DP grid: 1442401 nodes"),
        (["compare", "--T", "1000000000", "--out", "o"], "request needs about"),
    ],
)
def test_oversized_requests_are_refused_before_anything_runs(
    argv: list[str], needle: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "solve", _never)
    monkeypatch.setattr(cli, "compare", _never)
    code, _, err = _main(*argv)
    assert code == 2
    line = _one_line(err)
    assert needle in line and ("cap of 1,000,000" in line or "TRAJOPT_MAX_MEMORY_GB" in line)
    assert not (tmp_path / "x.json").exists()


def test_memory_limit_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli, "solve", _never)
    monkeypatch.setenv(limits.ENV_MAX_MEMORY_GB, "0.001")
    code, _, err = _main("solve")
    assert code == 2 and "> limit 0.001 GiB" in _one_line(err)
    monkeypatch.setenv(limits.ENV_MAX_MEMORY_GB, "lots")
    code, _, err = _main("solve")
    assert code == 2 and limits.ENV_MAX_MEMORY_GB in _one_line(err)


def test_estimate_grows_with_the_request() -> None:
    sc = trajopt.make_scenario(0)
    base = limits.estimate_request(sc, 240.0)
    assert base.total_bytes < limits.memory_limit_bytes()
    assert "169 nodes x 31 steps, 9 moves" in base.detail
    finer = limits.estimate_request(sc, 240.0, "dp", {"spacing": 50.0})
    longer = limits.estimate_request(sc, 2400.0)
    mip = limits.estimate_request(sc, 240.0, "mip")
    assert min(finer.total_bytes, longer.total_bytes, mip.total_bytes) > base.total_bytes
    with pytest.raises(limits.MemoryLimitError, match="limit 1e-06 GiB"):
        limits.check_request(sc, 240.0, limit_gb=1e-6)
    assert issubclass(limits.MemoryLimitError, trajopt.TrajoptError)


def test_grid_moves_count_every_offset_within_reach() -> None:
    assert limits.grid_moves(1.416, 13) == 9  # the paper's grid: hover, 4 axial, 4 diagonal
    assert limits.grid_moves(1.0, 13) == 5
    assert limits.grid_moves(2.0, 13) == 13
    brute = sum(1 for x in range(-9, 10) for y in range(-9, 10) if x * x + y * y <= 9.5**2)
    assert limits.grid_moves(9.5, 100) == brute
    assert limits.grid_moves(50.0, 3) == 25  # bounded by the grid


def test_ppp_counts_are_refused_before_drawing() -> None:
    with pytest.raises(limits.MemoryLimitError, match="lambda_ue"):
        trajopt.make_scenario(0, "ppp", lambda_ue=1e9)
    with pytest.raises(trajopt.TrajoptError, match="lambda_mbs"):
        trajopt.make_scenario(0, "ppp", lambda_mbs=True)


@pytest.mark.parametrize("n_ue", [1, 37, 100])
def test_chunked_evaluation_is_bit_identical(n_ue: int, monkeypatch: pytest.MonkeyPatch) -> None:
    sc = trajopt.make_scenario(3, n_ue=n_ue, uav_link="mixture")
    wp = trajopt.solve(sc, T=240.0).waypoints
    whole = trajopt.evaluate(sc, wp, "pf")
    monkeypatch.setattr(rate_map_module, "EVAL_CHUNK_ELEMENTS", 7 * n_ue + 3)
    chunked = trajopt.evaluate(sc, wp, "pf")
    for name in ("objective", "objective_continuous", "capacity", "capacity_continuous",
                 "outage", "outage_continuous"):  # fmt: skip
        assert getattr(chunked, name) == getattr(whole, name), name
    assert np.array_equal(chunked.per_step, whole.per_step)
    assert np.array_equal(chunked.per_ue_capacity, whole.per_ue_capacity)


@pytest.mark.parametrize("uav_link", ["hata", "mixture"])
def test_repeated_positions_are_evaluated_once_with_the_same_bits(
    uav_link: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A trajectory hovering for most of T: the channel sees each distinct position once,
    and every metric is the bits of the rates of all positions computed in one call."""
    sc = trajopt.make_scenario(3, n_ue=37, uav_link=uav_link, backhaul=uav_link == "mixture")
    wp = np.array(trajopt.solve(sc, T=160.0).waypoints)
    wp = np.vstack([wp[:-1], np.repeat(wp[-2:-1], 40, axis=0), wp[-1:]])  # 40 hovering steps
    n = wp.shape[0] - 1
    T = n * sc.delta
    ch = channel_for(sc)
    samples = trajopt.PiecewiseLinear(wp, T).sample(np.arange(int(T)) * 1.0)
    rates_c, rates = ch.rates(samples), ch.rates(wp[:n])  # the oracle: one call each
    seen: list[int] = []
    original = type(ch).rates

    def counting(self: Any, positions: Any) -> Any:
        seen.append(len(positions))
        return original(self, positions)

    monkeypatch.setattr(type(ch), "rates", counting)
    ev = trajopt.evaluate(sc, wp, "pf", channel=ch)
    obj = get_objective("pf")
    # one call for the waypoints and the samples: each distinct position of either, once
    assert sum(seen) == len(np.unique(np.vstack([wp[:n], samples]), axis=0))
    assert sum(seen) < n + len(samples) // 2
    assert ev.objective == float(obj(rates).sum())
    assert ev.objective_continuous == float(obj(rates_c).sum() * n / len(samples))
    assert ev.capacity_continuous == float(rates_c.mean())
    assert ev.outage_continuous == float(np.mean(rates_c < sc.outage_threshold))
    assert np.array_equal(ev.per_ue_capacity, rates.mean(axis=0))


# ---------------------------------------------------------------------------- exit codes
@pytest.mark.parametrize(
    ("command", "target"), [(["solve"], "solve"), (["compare", "--out", "o"], "compare")]
)
def test_ctrl_c_exits_130_with_one_line(
    command: list[str], target: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupt(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, target, interrupt)
    code, _, err = _main(*command)
    assert code == 130 and _one_line(err) == "trajopt: interrupted"


def test_memory_error_and_internal_errors_exit_1_with_one_line(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def oom(*args: Any, **kwargs: Any) -> Any:
        raise MemoryError

    monkeypatch.setattr(cli, "solve", oom)
    code, _, err = _main("solve")
    assert code == 1 and "out of memory" in _one_line(err)

    def bug(*args: Any, **kwargs: Any) -> Any:
        raise ZeroDivisionError("injected")

    monkeypatch.setattr(cli, "solve", bug)
    code, _, err = _main("solve")
    assert code == 1 and "internal error: ZeroDivisionError: injected" in _one_line(err)
    code, _, err = _main("--debug", "solve")
    assert code == 1 and "Traceback" in err and err.strip().endswith("for the traceback)")
    code, _, err = _main("solve", "--T", "40", "--debug")
    assert code == 2 and "Traceback" in err and "T_min" in err.strip().splitlines()[-1]


def _file(tmp_path: Path, name: str, data: bytes) -> str:
    p = tmp_path / name
    p.write_bytes(data)
    return str(p)


def test_bad_option_values_exit_2_naming_the_users_option(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cli, "solve", _never)
    code, _, err = _main("solve", "--set", "spacing=abc")
    assert code == 2 and "--set spacing must be a number" in _one_line(err)
    code, _, err = _main("solve", "--set", "spacing=true")
    assert code == 2 and "--set spacing" in _one_line(err)
    strings = _file(tmp_path, "w.json", b'[["a", "b"], [1, 2]]')
    code, _, err = _main("solve", "--method", "ipopt", "--warm-start", strings)
    assert code == 2 and "--warm-start" in _one_line(err) and "w.json" in err
    binary = _file(tmp_path, "b.json", b"\xff\xfe[[0, 0], [1, 1]]")
    code, _, err = _main("solve", "--method", "ipopt", "--warm-start", binary)
    line = _one_line(err)
    assert code == 2 and "b.json" in line and "UTF-8" in line and "_warm_start" not in line
    code, _, err = _main("solve", "--method", "mip", "--no-fly", '[["a", 1]]')
    assert code == 2 and "--no-fly" in _one_line(err)
    code, _, err = _main("solve", "--method", "mip", "--min-rate", '{"x": 1}')
    assert code == 2 and "--min-rate" in _one_line(err)


def test_a_good_warm_start_file_is_read_as_floats(tmp_path: Path) -> None:
    path = _file(tmp_path, "w.json", json.dumps({"waypoints": [[0, 0], [100, 100.5]]}).encode())
    assert cli_args._warm_start(path) == [[0.0, 0.0], [100.0, 100.5]]


# ---------------------------------------------------------------------------- output paths
def test_output_paths_are_checked_before_solving(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cli, "solve", _never)
    monkeypatch.setattr(cli, "compare", _never)
    a_file = tmp_path / "existing.csv"
    a_file.write_text("x")
    code, _, err = _main("compare", "--out", str(a_file))
    assert code == 2 and str(a_file) in _one_line(err) and ".tmp" not in err
    code, _, err = _main("compare", "--out", str(a_file / "sub"))
    assert code == 2 and "is a file, not a folder" in _one_line(err)
    code, _, err = _main("solve", "--out", str(tmp_path))
    line = _one_line(err)
    assert code == 2 and f"--out {tmp_path} is a folder" in line and ".tmp" not in line
    code, _, err = _main("scenario", "--out", str(a_file / "s.json"))
    assert code == 2 and str(a_file) in _one_line(err)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["reproduce", "--studies", ","], "--studies names no study"),
        (["reproduce", "--studies", " , ,"], "--studies names no study"),
        (["reproduce", "--cluster", "notaurl"], "--cluster"),
        (["reproduce", "--cluster", "tcp://host:port"], "--cluster"),
        (["compare", "--methods", ",", "--out", "o"], "--methods"),
    ],
)
def test_empty_or_malformed_lists_are_refused(
    argv: list[str], needle: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, _, err = _main(*argv)
    assert code == 2 and needle in _one_line(err)
    assert not (tmp_path / "trajopt-reproduce" / "runs.csv").exists()


# ---------------------------------------------------------------------------- permissions
@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_get_the_umask_permissions(tmp_path: Path, umask: int, mode: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    old = os.umask(umask)
    try:
        write_json_atomic(tmp_path / "a.json", {"x": 1})
        write_text_atomic(tmp_path / "b.md", "text")
        fig = plt.figure(figsize=(1, 1))
        save_figure_atomic(fig, tmp_path / "c.png")
        plt.close(fig)
    finally:
        os.umask(old)
    for name in ("a.json", "b.md", "c.png"):
        assert (tmp_path / name).stat().st_mode & 0o777 == mode, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.md", "c.png"]


def test_a_failed_write_names_the_target_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    target.mkdir()  # a folder where the file should go: the rename fails
    with pytest.raises(OSError) as info:
        write_json_atomic(target, {"x": 1})
    assert info.value.filename == str(target)
    assert list(tmp_path.iterdir()) == [target]


# ---------------------------------------------------------------------------- progress
class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_plain_lines_every_5_percent_off_a_terminal() -> None:
    log = io.StringIO()
    printed = None
    for done in range(1001):
        if write_progress(log, f"{done}/1000 runs   ", done, 1000, printed):
            printed = done
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines[0] == "0/1000 runs" and lines[-1] == "1000/1000 runs"
    assert [int(x.split("/")[0]) for x in lines] == list(range(0, 1001, 50))
    tty = _Terminal()
    write_progress(tty, "1/2", 1, 2, None)
    write_progress(tty, "2/2", 2, 2, 1)
    assert tty.getvalue() == "\r1/2\r2/2\n"


def test_compare_progress_off_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    log = io.StringIO()
    sc = trajopt.make_scenario(0, n_ue=3)
    monkeypatch.setattr(cmp, "compare", lambda *a, **k: None)
    cmp.compare_networks(40, 0, 240.0, "pf", ["dp"], make=lambda s: sc, stream=log)
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 21 and lines[-1].startswith("[" + "#" * 30 + "] 40/40 networks")


def test_the_memory_limit_given_is_the_one_every_solve_uses(monkeypatch, tmp_path: Path) -> None:
    """``--max-memory-gb`` raises the limit for the solve itself, not only for the CLI's own
    check: a small environment default must not refuse what the flag allows."""
    monkeypatch.setenv(limits.ENV_MAX_MEMORY_GB, "0.000001")  # about 1 kB: refuses anything
    code, _, err = _main("solve", "--seed", "3", "--out", str(tmp_path / "r.json"))
    assert code == 2 and "limit" in _one_line(err)
    code, _, err = _main(
        "solve", "--seed", "3", "--max-memory-gb", "8", "--out", str(tmp_path / "r.json")
    )
    assert code == 0, err
    code, _, err = _main(
        "compare", "--seed", "3", "--methods", "dp,mip", "--max-memory-gb", "8",
        "--no-figures", "--out", str(tmp_path / "c"),
    )  # fmt: skip
    assert code == 0, err
    sc = trajopt.make_scenario(seed=3)
    assert trajopt.solve(sc, "dp", max_memory_gb=8).ok
    with pytest.raises(limits.MemoryLimitError):
        trajopt.solve(sc, "dp")


def test_the_public_api_names_a_wrong_argument_and_creates_no_folder_unasked(tmp_path) -> None:
    sc = trajopt.make_scenario(seed=0, n_ue=10)
    wp = [[0.0, 0.0], [100.0, 100.0]]
    with pytest.raises(trajopt.TrajoptError, match="needs a Scenario"):
        trajopt.evaluate(None, wp)
    for bad in (None, wp):
        with pytest.raises(trajopt.TrajoptError, match="needs a Trajectory"):
            trajopt.energy(bad)
    from trajopt.compare import compare

    with pytest.raises(trajopt.TrajoptError, match="given twice: \\['dp'\\]"):
        compare(sc, 240.0, methods=["dp", "mip", "dp"])
    res = trajopt.solve(sc, "dp")
    savers = {
        "scenario": lambda p, **kw: sc.to_json(p, **kw),
        "problem": lambda p, **kw: trajopt.Problem(sc, 240.0).to_json(p, **kw),
        "result": lambda p, **kw: res.save(p, **kw),
    }
    for name, save in savers.items():
        missing = tmp_path / name / "b"
        with pytest.raises(trajopt.TrajoptError, match="does not exist"):
            save(missing / f"{name}.json")
        assert not missing.exists()
        save(missing / f"{name}.json", mkdir=True)
        assert (missing / f"{name}.json").is_file()
