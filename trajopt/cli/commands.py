"""The ``trajopt`` command line.

``trajopt scenario`` writes a seeded random network; ``trajopt solve`` solves one
scenario with one method and prints a one-screen summary; ``trajopt compare`` runs every
method on one scenario; ``trajopt reproduce`` runs the paper's studies.

Exit status, from one handler in :func:`main`: 0 done; 1 a solver failed (or, for
``compare``, some method did), the machine ran out of memory, or an internal error;
2 bad input (a malformed file or option, an infeasible mission, a request above the
memory limit, an output path that cannot be written, a locked output folder); 130
interrupted (Ctrl-C). Every error is one line on stderr; ``--debug`` adds the traceback.
Everything the user gave is checked before the first solve: the files, the option
values (in this layer, against the method's signature), the output paths and the
memory estimate of :func:`trajopt.util.limits.check_request`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import sys
import traceback
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from trajopt.api import solve
from trajopt.cli.args import (
    _METHOD_FLAGS,
    _NONE,
    _SCENARIO_FLAGS,
    CLIError,
    Parser,
    _check_option_values,
    _check_out_dir,
    _check_out_file,
    _count,
    _floats,
    _names,
    _number,
    _option,
    _seconds,
    _seed,
    _solver_option,
)
from trajopt.compare.comparison import (
    COMPARE_METHODS,
    REFUSED,
    aggregate,
    compare,
    compare_networks,
    default_methods,
    refusal,
    write_outputs,
)
from trajopt.errors import TrajoptError, lookup
from trajopt.methods import METHODS
from trajopt.model.network import LAYOUTS, make_scenario
from trajopt.model.scenario import (
    Scenario,
)
from trajopt.motion.bezier import SMOOTHERS
from trajopt.problem.objectives import OBJECTIVES, objective_from
from trajopt.problem.presets import PRESETS, Preset, get_preset
from trajopt.problem.problem import PROBLEM_KEYS, Problem
from trajopt.util.io import read_json, save_json, write_json_atomic
from trajopt.util.limits import (
    ENV_MAX_SECONDS,
    SWEEP_SHARE,
    Estimate,
    MemoryLimitError,
    TimeLimitError,
    check_repeated,
    check_request,
    check_workers,
    estimate_request,
    max_workers,
    memory_limit_bytes,
)

__all__ = ["build_parser", "main"]

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``trajopt``."""
    # Global flags, accepted before or after the command (SUPPRESS: a subcommand's
    # default does not overwrite the value given before it).
    common = Parser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
    )
    common.add_argument(
        "--max-memory-gb",
        type=_number("--max-memory-gb", positive=True),
        default=argparse.SUPPRESS,
        metavar="GB",
        help="memory limit of one request [GiB] (TRAJOPT_MAX_MEMORY_GB; default 8, or half "
        "the physical memory if less)",
    )
    common.add_argument(
        "--max-seconds",
        type=_seconds("--max-seconds"),
        default=argparse.SUPPRESS,
        metavar="S",
        help="time limit of one request's estimate [s], inf for none (TRAJOPT_MAX_SECONDS; "
        "default 3600)",
    )
    parser = Parser(
        prog="trajopt",
        description="UAV trajectory optimisation for a cellular downlink (see README).",
        parents=[common],
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    def add(name: str, text: str, out: bool = True) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=text, parents=[common])
        if out:
            p.add_argument(
                "--mkdir",
                action="store_true",
                help="create the missing folders of --out outside the current directory",
            )
        return p

    p_sc = add("scenario", "write a seeded random network as a scenario file")
    p_sc.add_argument("--seed", type=_seed, default=None, help="RNG seed (default 0)")
    _add_preset_flag(p_sc)
    p_sc.add_argument("--layout", choices=sorted(LAYOUTS), default="fixed")
    p_sc.add_argument("--n-mbs", type=_count("--n-mbs"), default=None, help="fixed: MBSs (4)")
    p_sc.add_argument("--n-ue", type=_count("--n-ue"), default=None, help="fixed: UEs (100)")
    p_sc.add_argument(
        "--lambda-mbs",
        type=_number("--lambda-mbs", positive=True),
        default=None,
        help="ppp: MBSs per km^2 (4)",
    )
    p_sc.add_argument(
        "--lambda-ue",
        type=_number("--lambda-ue", positive=True),
        default=None,
        help="ppp: UEs per km^2 (100)",
    )
    p_sc.add_argument("--out", required=True, help="scenario JSON to write")

    add("methods", "list the methods and the constraints and objectives each honours", out=False)

    p_so = add("solve", "solve one scenario with one method")
    p_so.add_argument("scenario", nargs="?", help="scenario JSON (default: the paper's, seed 0)")
    p_so.add_argument("--seed", type=_seed, default=None, help="solve a seeded fixed network")
    _add_preset_flag(p_so)
    p_so.add_argument("--method", choices=sorted(METHODS), default="dp")
    p_so.add_argument(
        "--objective",
        choices=sorted(OBJECTIVES),
        default=None,
        help="objective (default: the scenario file's, else pf)",
    )
    p_so.add_argument(
        "--T",
        type=_number("--T", positive=True),
        default=None,
        help="mission duration [s] (default: the scenario file's, else 240)",
    )
    _add_scenario_flags(p_so)
    p_so.add_argument(
        "--smooth",
        choices=sorted(SMOOTHERS),
        default=None,
        help="smooth the method's waypoints (reported: the curve at t_i)",
    )
    for flag, dest, kind, text in _METHOD_FLAGS:
        if kind is None:
            p_so.add_argument(
                flag, dest=f"opt_{dest}", action="store_true", default=None, help=text
            )
        else:
            p_so.add_argument(flag, dest=f"opt_{dest}", type=kind, default=None, help=text)
    p_so.add_argument(
        "--solver-option",
        type=_solver_option,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="a backend option passed through as given, VALUE read as JSON or as a word "
        "(repeatable), e.g. ipopt.linear_solver=mumps",
    )
    p_so.add_argument(
        "--set",
        type=_option,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="a method option, VALUE read as JSON (repeatable)",
    )
    p_so.add_argument("--out", default=None, help="result JSON to write")
    p_so.add_argument(
        "--sample-dt",
        type=_number("--sample-dt", positive=True),
        default=None,
        metavar="S",
        help='also write "samples": the flight every S seconds (t, position, velocity; an '
        "OCP's state and control) into --out",
    )

    p_cmp = add("compare", "every formulation on one scenario, one exact metric")
    p_cmp.add_argument("scenario", nargs="?", help="scenario JSON (default: the paper's, seed 0)")
    p_cmp.add_argument(
        "--seed", type=_seed, default=None, help="seeded fixed network (first seed with --networks)"
    )
    _add_preset_flag(p_cmp)
    p_cmp.add_argument(
        "--networks",
        type=_count("--networks"),
        default=1,
        help="aggregate over this many seeded networks (1)",
    )
    p_cmp.add_argument(
        "--objective",
        choices=sorted(OBJECTIVES),
        default=None,
        help="objective (default: the scenario file's, else pf)",
    )
    p_cmp.add_argument(
        "--T",
        type=_number("--T", positive=True),
        default=None,
        help="mission duration [s] (default: the scenario file's, else 240)",
    )
    _add_scenario_flags(p_cmp)
    p_cmp.add_argument(
        "--methods",
        default=None,
        # the rows' names, not default_methods(): that imports every method's module
        # (cvxpy, casadi) to read its signature, on every command's parser
        help="comma-separated rows (default: every available one of "
        + ",".join(n for n, row in COMPARE_METHODS.items() if row.default)
        + "; also "
        + ",".join(n for n, row in COMPARE_METHODS.items() if not row.default)
        + " by name)",
    )
    p_cmp.add_argument(
        "--refine",
        type=_floats,
        default=None,
        metavar="SPACINGS",
        help="instead of the rows, the DP's optimum at each grid spacing [m] (e.g. "
        "100,50,25,20) beside the continuous methods' (writes refinement.json)",
    )
    p_cmp.add_argument(
        "--bound",
        nargs="?",
        const="discrete",
        default=None,
        metavar="METRICS",
        help="also the certified upper bound on the optimum and each row's certified gap "
        "(UB - J) / |J|: on the discrete metric (about 3 s on the paper's network), or on "
        "METRICS, discrete and/or continuous (about 17 s), comma-separated; with --refine, "
        "the bound at each spacing as the cells",
    )
    p_cmp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p_cmp.add_argument("--out", default="trajopt-out", help="output folder (trajopt-out)")

    p_rep = add("reproduce", "the paper's studies over many seeded networks, on Dask (resumable)")
    p_rep.add_argument(
        "--studies",
        default=None,
        help="comma-separated study names (default: the paper's; --list names them all)",
    )
    p_rep.add_argument(
        "--list", action="store_true", help="list the studies, which run by default, and exit"
    )
    p_rep.add_argument(
        "--networks", type=_count("--networks"), default=None, help="networks per point (30)"
    )
    p_rep.add_argument(
        "--quick", action="store_true", help="2 networks, T in {80, 240} s, extras on 1 network"
    )
    p_rep.add_argument(
        "--bound",
        action="store_true",
        help="also the certified upper bound on each extra network's optimum, and every "
        "method's certified gap to it in the report (about 1.2 s a run)",
    )
    p_rep.add_argument(
        "--cluster", default=None, metavar="tcp://HOST:PORT", help="a running Dask scheduler"
    )
    p_rep.add_argument(
        "--workers", type=_count("--workers"), default=None, help="LocalCluster workers (cores)"
    )
    p_rep.add_argument(
        "--out", default="trajopt-reproduce", help="output folder (trajopt-reproduce)"
    )
    return parser


#: Scenario overrides on the command line: (flag, field, choices; None for a switch, a type
#: otherwise, help). Choice values are written with hyphens on the command line
#: (``backhaul-limited``) and with underscores in the scenario (``backhaul_limited``).
def _add_scenario_flags(parser: argparse.ArgumentParser) -> None:
    for flag, dest, kind, text in _SCENARIO_FLAGS:
        if kind is None:
            parser.add_argument(flag, dest=dest, action="store_true", default=None, help=text)
        elif isinstance(kind, Mapping):
            parser.add_argument(
                flag, dest=dest, choices=[c.replace("_", "-") for c in kind], default=None,
                help=text,
            )  # fmt: skip
        else:
            parser.add_argument(flag, dest=dest, type=kind, default=None, help=text)


def _add_preset_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help="a named problem (its network drawn with --seed, default the preset's; its T "
        "and objective unless given): " + "; ".join(f"{p.name}: {p.description}"
                                                    for p in PRESETS.values()),
    )  # fmt: skip


def _preset(args: argparse.Namespace) -> Preset | None:
    """The preset asked for (``--preset``), refused beside a scenario file."""
    name = getattr(args, "preset", None)
    if name is None:
        return None
    if getattr(args, "scenario", None) is not None:
        raise CLIError("give a scenario file or --preset, not both")
    return get_preset(name)


def _scenario_overrides(args: argparse.Namespace) -> dict[str, Any]:
    out = {}
    for _, dest, kind, _ in _SCENARIO_FLAGS:
        value = getattr(args, dest)
        if value is not None:
            out[dest] = value.replace("-", "_") if isinstance(kind, Mapping) else value
    return out


def _load_problem(args: argparse.Namespace) -> tuple[Scenario, dict[str, Any]]:
    """The scenario, and what its file poses of the problem (``T``, ``objective``,
    ``constraints``; :data:`~trajopt.problem.problem.PROBLEM_KEYS`)."""
    if args.scenario is not None and args.seed is not None:
        raise CLIError("give a scenario file or --seed, not both")
    posed: dict[str, Any] = {}
    preset = _preset(args)
    if preset is not None:
        sc = preset.scenario(args.seed)
        posed = {"T": preset.T, "objective": preset.objective}
    elif args.scenario:
        data = read_json(args.scenario, "scenario file")
        if isinstance(data, dict):
            posed = {k: data.pop(k) for k in PROBLEM_KEYS if k in data}
        sc = Scenario.from_dict(data)
    else:
        sc = make_scenario(args.seed or 0)
    overrides = _scenario_overrides(args)
    return (sc.replace(**overrides) if overrides else sc), posed


def _posed(args: argparse.Namespace, posed: Mapping[str, Any]) -> tuple[Any, float, Any]:
    """The objective, T and constraints asked for: the flags, else the scenario file's,
    else ``pf`` and 240 s (no constraints)."""
    objective = args.objective or objective_from(posed.get("objective", "pf"))
    # the file's T and constraints as written: the request's checks and the Problem refuse
    # a T that is not a number ("240", true) and constraints that are not a list of entries
    T = args.T if args.T is not None else posed.get("T", 240.0)
    return objective, T, posed.get("constraints")


# ---------------------------------------------------------------------------- checks
def _memory_limit(args: argparse.Namespace) -> float | None:
    return getattr(args, "max_memory_gb", None)


# ---------------------------------------------------------------------------- commands
def _say(text: str) -> None:
    """Print to stdout; a closed pipe (``| head``) silences the rest instead of failing."""
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        _silence_stdout()


def _cmd_scenario(args: argparse.Namespace) -> int:
    params = {
        k: v
        for k, v in (
            ("n_mbs", args.n_mbs),
            ("n_ue", args.n_ue),
            ("lambda_mbs", args.lambda_mbs),
            ("lambda_ue", args.lambda_ue),
        )
        if v is not None
    }
    _check_out_file(args.out, mkdir=args.mkdir)
    preset = _preset(args)
    if preset is not None:
        if params or args.layout != "fixed":
            raise CLIError("--preset sets the network: give no --layout, --n-mbs, --n-ue, ...")
        data = preset.to_dict(args.seed)
        save_json(args.out, data, mkdir=True)  # the folder policy is _check_out_file's
        seed = preset.seed if args.seed is None else args.seed
        _say(f"wrote {args.out}: preset {preset.name}, {len(data['mbs'])} MBSs, "
             f"{len(data['ue'])} UEs (seed {seed}), T = {preset.T:g} s")  # fmt: skip
        return 0
    seed = args.seed or 0
    sc = make_scenario(seed, args.layout, **params)
    sc.to_json(args.out, mkdir=True)  # the folder policy is _check_out_file's, done above
    _say(f"wrote {args.out}: {sc.n_mbs} MBSs, {sc.n_ue} UEs ({args.layout}, seed {seed})")
    return 0


#: Bytes of one sample of ``--sample-dt`` (t, x, y) on its way to the result file: the
#: arrays, the Python floats and lists, and the JSON text (measured: about 150).
_SAMPLE_BYTES = 256


def _check_samples(T: float, sample_dt: float | None, limit_gb: float | None) -> None:
    """Refuse a ``--sample-dt`` whose samples would not fit in the memory limit."""
    if sample_dt is None:
        return
    n = math.ceil(T / sample_dt - 1e-9) + 1
    limit = memory_limit_bytes(limit_gb)
    if n * _SAMPLE_BYTES > limit:
        fits = T / (limit / _SAMPLE_BYTES - 1)
        raise CLIError(
            f"--sample-dt {sample_dt:g} makes {n:.3g} samples of the flight, about "
            f"{n * _SAMPLE_BYTES / 2**30:.3g} GiB > limit {limit / 2**30:.3g} GiB; "
            f"--sample-dt >= {float(f'{fits:.3g}') * 1.001:.3g} s fits"
        )


def _cmd_solve(args: argparse.Namespace) -> int:
    if args.out:
        _check_out_file(args.out, mkdir=args.mkdir)
    sc, posed = _load_problem(args)
    objective, T, constraints = _posed(args, posed)
    options = dict(args.set or [])
    given = {k: f"--set {k.replace('_', '-')}" for k in options}
    for flag, dest, _, _ in _METHOD_FLAGS:
        value = getattr(args, f"opt_{dest}")
        if value is not None:
            options[dest] = None if value is _NONE else value
            given[dest] = flag
    if args.solver_option:
        options["solver_options"] = dict(args.solver_option)
        given["solver_options"] = "--solver-option"
    _check_option_values(args.method, options, given)
    check_request(sc, T, args.method, options, objective=objective, limit_gb=_memory_limit(args))
    _check_samples(T, args.sample_dt, _memory_limit(args))
    res = solve(
        sc, method=args.method, objective=objective, T=T, smooth=args.smooth,
        max_memory_gb=_memory_limit(args), constraints=constraints, **options,
    )  # fmt: skip
    if args.out:  # written before printing: a closed pipe must not lose it
        # the saved result (trajopt.load_result and --warm-start read it back exactly)
        write_json_atomic(args.out, res.to_dict(exact=True, sample_dt=args.sample_dt))
    _say(_summary(res))
    _explain_infeasible(res)
    if args.out:
        _say(f"wrote {args.out}")
    return 0 if res.ok else EXIT_FAILED


def _summary(res: Any) -> str:
    """``res.summary()`` with N from ``T / dt`` when no path came back, and without the
    reasons of an infeasible result in its status line (:func:`_explain_infeasible` prints
    them on stderr)."""
    because = res.stats.get("infeasible_because")
    out = []
    for line in res.summary().splitlines():
        if line.startswith("mission") and res.n_steps is None:
            line = line.replace("N = None", f"N = {round(res.T / res.dt)}")
        if line.startswith("status") and because:
            line = f"status        {res.status}"
        out.append(line)
    return "\n".join(out)


def _explain_infeasible(res: Any) -> None:
    """The reasons of an infeasible result (``stats["infeasible_because"]``), one a line on
    stderr: a diagnosis, like an error, while the summary stays on stdout for a pipe."""
    for reason in res.stats.get("infeasible_because") or ():
        print(f"trajopt: {res.status} because {reason}", file=sys.stderr)


def _row_estimate(
    sc: Scenario, T: float, name: str, limit_gb: float | None, objective: Any = None
) -> Estimate:
    """The estimate of one comparison row, refused (naming the row) above a limit."""
    row = COMPARE_METHODS[name]
    try:
        return check_request(
            sc, T, row.method, dict(row.options), objective=objective, limit_gb=limit_gb
        )
    except TrajoptError as exc:
        raise type(exc)(f"row {name}: {exc}") from None


def _check_compare(
    problem: Problem, methods: Sequence[str] | None, networks: int, limit_gb: float | None
) -> None:
    """The memory and time checks of every row of a comparison that takes ``problem`` (a
    refused row is not solved), over its networks (unknown rows: compare names them). Every
    network of a sweep has the first one's sizes. Only the DP above a limit is fatal; another
    row's record says it was refused, and why (its solve makes the same check)."""
    names = default_methods() if methods is None else list(methods)
    rows = [n for n in dict.fromkeys(["dp", *names]) if n in COMPARE_METHODS]
    rows = [n for n in rows if refusal(n, problem) is None]
    ests = []
    for name in rows:
        try:
            ests.append(
                _row_estimate(problem.scenario, problem.T, name, limit_gb, problem.objective)
            )
        except (MemoryLimitError, TimeLimitError):
            if name == "dp":  # the reference of every gap: without it, no comparison
                raise
            # another row above a limit is refused in its record (its solve checks the same
            # estimate before allocating), and the rows that fit still run
    per_network = sum(e.seconds for e in ests)
    check_repeated(
        f"trajopt compare ({len(ests)} rows a network)", "--networks", networks,
        lambda n: n * per_network, limit_gb=limit_gb,
    )  # fmt: skip


def _cmd_compare(args: argparse.Namespace) -> int:
    methods = None if args.methods is None else _names(args.methods, "--methods", "method")
    _check_out_dir(args.out, mkdir=args.mkdir)
    if args.refine is not None:
        return _refine(args, methods)
    if args.networks > 1:
        if args.scenario is not None:
            raise CLIError("--networks draws seeded networks: give --seed, not a scenario file")
        overrides = _scenario_overrides(args)
        preset = _preset(args)
        posed = {} if preset is None else {"T": preset.T, "objective": preset.objective}
        objective, T, _ = _posed(args, posed)

        def make(seed: int) -> Scenario:
            if preset is not None:
                return preset.scenario(seed, **overrides)
            return make_scenario(seed, **overrides)

        first_problem = Problem(make(args.seed or 0), T, objective)
        _check_compare(first_problem, methods, args.networks, _memory_limit(args))
        comps = compare_networks(
            args.networks, args.seed or 0, T, objective, methods, make=make,
            max_memory_gb=_memory_limit(args), bound=_bound_arg(args),
        )  # fmt: skip
        agg = aggregate(comps)
        first = args.seed or 0
        head = (
            f"{args.networks} networks (seeds {first}..{first + args.networks - 1}), "
            f"{first_problem.objective}, T = {T:g} s; gap_rel = (J - J_dp) / |J_dp|"
        )
        lines = [_aggregate_table(agg)]
    else:
        sc, posed = _load_problem(args)
        objective, T, constraints = _posed(args, posed)
        problem = Problem(sc, T, objective, constraints)
        _check_compare(problem, methods, 1, _memory_limit(args))
        comps = [compare(problem, methods=methods, max_memory_gb=_memory_limit(args),
                         bound=_bound_arg(args))]  # fmt: skip
        lines = [comps[0].table()]
    # the files first: a closed pipe on stdout must not lose them
    paths = write_outputs(comps, args.out, figures=not args.no_figures)
    if args.networks > 1:
        _say(head)
    for text in lines:
        _say(text)
    _say("wrote " + ", ".join(str(p) for p in paths))
    # a refused row is an answer (its method cannot honour the problem), not a failure
    ran = [r for c in comps for r in c.records if r["status"] != REFUSED]
    return 0 if all(r["ok"] for r in ran) else EXIT_FAILED


def _bound_arg(args: argparse.Namespace) -> tuple[str, ...]:
    """The metrics ``--bound`` names (none without it), checked before any solve."""
    from trajopt.compare.certify import bound_metrics

    return () if args.bound is None else bound_metrics(args.bound)


def _refine(args: argparse.Namespace, methods: list[str] | None) -> int:
    """``trajopt compare --refine``: the DP against the spacing, beside continuous optima."""
    from trajopt.compare.refinement import refine

    if args.networks > 1:
        raise CLIError("--refine studies one network: drop --networks")
    sc, posed = _load_problem(args)
    objective, T, constraints = _posed(args, posed)
    if constraints:
        raise CLIError(
            "trajopt compare --refine refines the grid of the unconstrained problem: drop the "
            "scenario file's constraints, or compare without --refine"
        )
    # the continuous methods' optima the refined DP tends to (every one registered here)
    continuous = [m for m in ("ipopt", "ocp", "sca") if m in METHODS]
    reference = continuous if methods is None else [m for m in methods if m in METHODS]
    for spacing in args.refine:  # each solve within the limits, before the first runs
        check_request(sc, T, "dp", {"spacing": spacing}, limit_gb=_memory_limit(args))
    # the refinement's table names its objective: one of the registered ones
    name = objective if isinstance(objective, str) else objective.name
    bound = _bound_arg(args)
    if bound and bound != ("discrete",):
        raise CLIError("--refine bounds the discrete metric, the DP's: give --bound alone")
    study = refine(sc, T, lookup(OBJECTIVES, name, "objective").name, args.refine,
                   reference=reference, bound=bool(bound))  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "refinement.json"]
    write_json_atomic(paths[0], study.to_dict())
    if not args.no_figures:
        from trajopt.compare.figures import plot_refinement

        paths.append(plot_refinement(study, out))
    _say(study.table())
    _say("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _agg_cell(entry: dict[str, Any], key: str, stat: str, spec: str, width: int) -> str:
    v = entry.get(key)
    return f"{'-':>{width}}" if v is None else f"{format(v[stat], spec):>{width}}"


def _aggregate_table(agg: dict[str, dict[str, Any]]) -> str:
    certified = [c for c in ("certified_gap", "certified_gap_continuous")
                 if any(e.get(c) is not None for e in agg.values())]  # fmt: skip
    names = {"certified_gap": "cert worst", "certified_gap_continuous": "cert_cont worst"}
    head = (
        f"{'method':<16}{'ok':>7}{'gap_rel mean':>14}{'median':>10}{'worst':>10}"
        + "".join(f"{names[c]:>16}" for c in certified)
        + f"{'v excess':>10}{'accel max':>11}{'turn max':>10}{'time med':>10}"
    )
    lines = [head, "-" * len(head)]
    for name, e in agg.items():
        lines.append(
            f"{name:<16}{e['n_ok']:>4}/{e['n']:<2}{_agg_cell(e, 'gap_rel', 'mean', '+.3%', 14)}"
            f"{_agg_cell(e, 'gap_rel', 'median', '+.3%', 10)}"
            f"{_agg_cell(e, 'gap_rel', 'worst', '+.3%', 10)}"
            + "".join(_agg_cell(e, c, "worst", ".3%", 16) for c in certified)
            + f"{_agg_cell(e, 'speed_excess', 'worst', '.3f', 10)}"
            f"{_agg_cell(e, 'max_accel', 'worst', '.2f', 11)}"
            f"{_agg_cell(e, 'max_turn_rate_deg_s', 'worst', '.1f', 10)}"
            f"{_agg_cell(e, 'solve_time_s', 'median', '.4f', 10)}"
        )
    return "\n".join(lines)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from trajopt.studies import SweepConfig, reproduce
    from trajopt.studies.cache import sweep_lock
    from trajopt.studies.definitions import DEFAULT_STUDIES, STUDIES
    from trajopt.studies.engine import check_scheduler

    if args.list:
        width = max(map(len, STUDIES))
        for name, study in STUDIES.items():
            when = "default" if name in DEFAULT_STUDIES else "when named"
            _say(f"{name:<{width}}  {when:<10}  {study.title}")
        return 0

    if args.cluster is not None and args.workers is not None:
        raise CLIError("--workers sizes the local cluster: give --cluster or --workers, not both")
    if args.cluster is not None:
        try:
            check_scheduler(args.cluster)
        except TrajoptError as exc:
            raise CLIError(f"--cluster: {exc}") from None
    if args.workers is not None:
        check_workers(args.workers, "--workers")
    given = None if args.studies is None else _names(args.studies, "--studies", "study")
    studies = DEFAULT_STUDIES if given is None else tuple(given)
    _check_out_dir(args.out, mkdir=args.mkdir)
    changes: dict[str, Any] = {"studies": studies}
    if args.networks is not None:
        changes["networks"] = args.networks
    if args.bound:
        from trajopt.studies.definitions import BOUND_ROW, EXTRA_METHODS

        changes["extra_methods"] = (*EXTRA_METHODS, BOUND_ROW)
    config = SweepConfig.quick_config(**changes) if args.quick else SweepConfig(**changes)
    if args.cluster is None:  # a cluster's size is unknown before it is reached
        _check_sweep(config, args.workers or max_workers(), _memory_limit(args))
    try:
        with sweep_lock(args.out):  # held over the sweep and the report
            res, paths = reproduce(config, args.out, scheduler=args.cluster, workers=args.workers)
    except KeyboardInterrupt:
        print(
            f"trajopt: interrupted; finished runs are cached in {args.out}/cache: run the same "
            "command again to resume",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    failed: dict[str, int] = {}
    for r in res.rows:
        if not r["ok"]:
            failed[r["status"]] = failed.get(r["status"], 0) + 1
    _say(
        f"{res.n_tasks} runs ({res.n_unique} distinct): {res.n_cached} cached, "
        f"{res.n_submitted} computed on {res.n_workers} worker(s) in {res.elapsed_s:.1f} s"
        + (
            "; without a trajectory: " + ", ".join(f"{n} {st}" for st, n in sorted(failed.items()))
            if failed
            else ""
        )
        + (
            f"; {res.n_recomputed} cache entries failed verification and were recomputed"
            if res.n_recomputed
            else ""
        )
    )
    _say(f"wrote {len(paths)} files in {args.out}: report.md, runs.csv, runs.json and figures")
    return 0


def _sweep_rows(config: Any) -> tuple[float, float]:
    """Seconds (in all) and peak bytes (of one run) of the runs of ``config``, estimated per
    distinct run shape on a seed-0 network of its sizes."""
    from trajopt.studies.engine import build_tasks

    shapes: dict[tuple[Any, ...], int] = {}
    fields_of: dict[str, tuple[tuple[str, Any], ...]] = {}
    for task in build_tasks(config):
        text = json.dumps(task.scenario)  # a fleet's entries are lists: keyed by their JSON
        fields_of[text] = task.scenario
        key = (task.method, task.objective_name, task.n_mbs, task.n_ue, task.T, text)
        shapes[key] = shapes.get(key, 0) + 1
    networks: dict[tuple[Any, ...], Scenario] = {}
    seconds, peak = 0.0, 0.0
    for (method, objective, n_mbs, n_ue, T, text), count in shapes.items():
        row = COMPARE_METHODS.get(method)
        if row is None:  # the bound (a second or two), or a row not registered here
            continue
        sc = networks.get((n_mbs, n_ue, text))
        if sc is None:
            sc = networks[(n_mbs, n_ue, text)] = make_scenario(
                0, n_mbs=n_mbs, n_ue=n_ue, **dict(fields_of[text])
            )
        est = estimate_request(sc, T, row.method, dict(row.options), objective)
        seconds += count * est.seconds * SWEEP_SHARE
        peak = max(peak, est.total_bytes)
    return seconds, peak


def _check_sweep(config: Any, workers: int, limit_gb: float | None) -> None:
    """Refuse a sweep whose time estimate (its runs' over the workers) or memory (one run per
    worker at once) exceeds the limits, naming the ``--networks`` that would fit."""
    base, peak = _sweep_rows(dataclasses.replace(config, networks=1, extra_networks=0))
    extra, _ = _sweep_rows(dataclasses.replace(config, networks=1, extra_networks=1))
    cap = config.extra_networks

    def seconds_of(n: int) -> float:
        with_extra = n if cap is None else min(n, cap)
        return (n * base + with_extra * (extra - base)) / workers

    check_repeated(
        f"trajopt reproduce (on {workers} worker(s))", "--networks", config.networks,
        seconds_of, peak_bytes=peak * workers, limit_gb=limit_gb,
    )  # fmt: skip


def _cmd_methods(args: argparse.Namespace) -> int:
    """The methods and what each honours (constraints, objectives)."""
    from trajopt.methods import SUPPORT_COLUMNS, support_matrix

    matrix = support_matrix()
    cols = ("method", *SUPPORT_COLUMNS)
    rows = [[name, *(cells[c] for c in SUPPORT_COLUMNS)] for name, cells in matrix.items()]
    width = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
    _say("  ".join(c.ljust(w) for c, w in zip(cols, width, strict=True)).rstrip())
    for r in rows:
        _say("  ".join(v.ljust(w) for v, w in zip(r, width, strict=True)).rstrip())
    return 0


_COMMANDS = {
    "scenario": _cmd_scenario,
    "solve": _cmd_solve,
    "methods": _cmd_methods,
    "compare": _cmd_compare,
    "reproduce": _cmd_reproduce,
}


def _error(message: str, debug: bool) -> None:
    if debug:
        traceback.print_exc(file=sys.stderr)
    print(f"trajopt: {message}".replace("\n", " "), file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit status.

    0 ok; 1 a solver failed, out of memory, or an internal error; 2 bad input; 130
    interrupted. Every error is one line on stderr (``--debug``: with the traceback).
    MemoryError is 1, not 2: the request passed the up-front checks (the memory estimate
    among them), so the input is not at fault; the machine had less memory free than the
    limit assumes (lower it with ``--max-memory-gb`` or ``TRAJOPT_MAX_MEMORY_GB``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        with _time_limit_env(getattr(args, "max_seconds", None)):
            return _COMMANDS[args.command](args)
    except (CLIError, TrajoptError) as exc:
        _error(f"error: {exc}", debug)
        return EXIT_USAGE
    except KeyboardInterrupt:
        _error("interrupted", debug)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into a closed reader (``| head``): not an error
        _silence_stdout()
        return 0
    except OSError as exc:
        _error(
            f"error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
            debug,
        )
        return EXIT_USAGE
    except MemoryError:
        _error(
            "error: out of memory: this machine has less free memory than the request "
            "needs; lower --max-memory-gb (or TRAJOPT_MAX_MEMORY_GB) to what it can give",
            debug,
        )
        return EXIT_FAILED
    except RecursionError:
        _error("error: input nested too deeply to be read", debug)
        return EXIT_USAGE
    except Exception as exc:  # a bug: one line, and the traceback on --debug
        _error(
            f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
            debug,
        )
        return EXIT_FAILED


@contextlib.contextmanager
def _time_limit_env(seconds: float | None) -> Iterator[None]:
    """``--max-seconds`` as ``TRAJOPT_MAX_SECONDS`` while the command runs: every check reads
    it, the solves inside a comparison and a sweep's workers (which inherit it) included."""
    if seconds is None:
        yield
        return
    before = os.environ.get(ENV_MAX_SECONDS)
    os.environ[ENV_MAX_SECONDS] = repr(seconds)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(ENV_MAX_SECONDS, None)
        else:
            os.environ[ENV_MAX_SECONDS] = before


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # no real stdout (captured in tests)
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
