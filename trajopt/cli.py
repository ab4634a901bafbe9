"""The ``trajopt`` command line.

``trajopt scenario`` writes a seeded random network; ``trajopt solve`` solves one
scenario with one method and prints a one-screen summary. Bad input exits with
status 2 and one line on stderr naming the problem, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from trajopt.api import solve
from trajopt.bezier import SMOOTHERS
from trajopt.compare import (
    aggregate,
    available_methods,
    compare,
    compare_networks,
    write_outputs,
)
from trajopt.errors import TrajoptError
from trajopt.io import write_json_atomic
from trajopt.methods import METHODS
from trajopt.network import LAYOUTS, make_scenario
from trajopt.objectives import OBJECTIVES
from trajopt.scenario import (
    AF_NAMES,
    ANTENNA_NAMES,
    BACKHAUL_MODEL_NAMES,
    RELAY_SHARE_NAMES,
    UAV_LINK_NAMES,
    Scenario,
)

__all__ = ["build_parser", "main"]

EXIT_USAGE = 2


class CLIError(Exception):
    """A usage error, reported on one line."""


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, with no usage dump."""

    def error(self, message: str) -> NoReturn:
        raise CLIError(message)


def _number(name: str, *, positive: bool = False) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number; got {text!r}") from None
        if positive and not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a positive finite number; got {text!r}")
        return value

    parse.__name__ = name
    return parse


def _whole(name: str, minimum: int) -> Any:
    """An argparse type: a whole number at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}; got {text!r}")
        return value

    parse.__name__ = name
    return parse


def _count(name: str) -> Any:
    return _whole(name, 1)


_seed = _whole("--seed", 0)


def _option(text: str) -> tuple[str, Any]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--set takes KEY=VALUE; got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # a bare word is a string
    return key.replace("-", "_"), value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``trajopt``."""
    parser = _Parser(
        prog="trajopt",
        description="UAV trajectory optimisation for a cellular downlink (see README).",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p_sc = sub.add_parser("scenario", help="write a seeded random network as a scenario file")
    p_sc.add_argument("--seed", type=_seed, default=0, help="RNG seed (default 0)")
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

    p_so = sub.add_parser("solve", help="solve one scenario with one method")
    p_so.add_argument("scenario", nargs="?", help="scenario JSON (default: the paper's, seed 0)")
    p_so.add_argument("--seed", type=_seed, default=None, help="solve a seeded fixed network")
    p_so.add_argument("--method", choices=sorted(METHODS), default="dp")
    p_so.add_argument("--objective", choices=sorted(OBJECTIVES), default="pf")
    p_so.add_argument(
        "--T", type=_number("--T", positive=True), default=240.0, help="mission duration [s] (240)"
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
        "--set",
        type=_option,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="a method option, VALUE read as JSON (repeatable)",
    )
    p_so.add_argument("--out", default=None, help="result JSON to write")

    p_cmp = sub.add_parser("compare", help="every formulation on one scenario, one exact metric")
    p_cmp.add_argument("scenario", nargs="?", help="scenario JSON (default: the paper's, seed 0)")
    p_cmp.add_argument(
        "--seed", type=_seed, default=None, help="seeded fixed network (first seed with --networks)"
    )
    p_cmp.add_argument(
        "--networks",
        type=_count("--networks"),
        default=1,
        help="aggregate over this many seeded networks (1)",
    )
    p_cmp.add_argument("--objective", choices=sorted(OBJECTIVES), default="pf")
    p_cmp.add_argument(
        "--T", type=_number("--T", positive=True), default=240.0, help="mission duration [s] (240)"
    )
    _add_scenario_flags(p_cmp)
    p_cmp.add_argument(
        "--methods",
        default=None,
        help="comma-separated rows (default: every available one: "
        + ",".join(available_methods())
        + ")",
    )
    p_cmp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p_cmp.add_argument("--out", default="trajopt-out", help="output folder (trajopt-out)")

    p_rep = sub.add_parser(
        "reproduce", help="the paper's studies over many seeded networks, on Dask (resumable)"
    )
    p_rep.add_argument(
        "--studies", default=None, help="comma-separated study names (default: every study)"
    )
    p_rep.add_argument(
        "--networks", type=_count("--networks"), default=None, help="networks per point (30)"
    )
    p_rep.add_argument(
        "--quick", action="store_true", help="2 networks, T in {80, 240} s, extras on 1 network"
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
_SCENARIO_FLAGS: tuple[tuple[str, str, Any, str], ...] = (
    ("--uav-link", "uav_link", UAV_LINK_NAMES, "UAV -> UE path-loss model (hata)"),
    ("--antenna", "antenna", ANTENNA_NAMES, "antennas of the UAV and the MBSs (omni)"),
    ("--backhaul", "backhaul", None, "the UAV is a two-hop AF relay of its MBS"),
    ("--backhaul-model", "backhaul_model", BACKHAUL_MODEL_NAMES, "MBS -> UAV model (uma)"),
    ("--af", "af", AF_NAMES, "end-to-end SIR of the AF relay (paper)"),
    ("--relay-share", "relay_share", RELAY_SHARE_NAMES, "share of relayed UEs (default)"),
    ("--shadowing-seed", "shadowing_seed", _seed, "seeded log-normal shadowing on MBS -> UAV"),
)


_NONE = object()  # "--warm-start none": pass None to the method


def _warm_start(text: str) -> Any:
    """``dp``, ``line``, ``none``, or a JSON file of waypoints (a list, or a result's)."""
    if text in ("dp", "line"):
        return text
    if text == "none":
        return _NONE
    try:
        data = json.loads(Path(text).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise argparse.ArgumentTypeError(
            f"must be dp, line, none or a JSON file of waypoints; no file {text!r}"
        ) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise argparse.ArgumentTypeError(f"cannot read waypoints from {text!r}: {exc}") from None
    waypoints = data.get("waypoints") if isinstance(data, dict) else data
    if not isinstance(waypoints, list):
        raise argparse.ArgumentTypeError(f"{text!r} holds no list of [x, y] waypoints")
    return waypoints


def _json_value(name: str) -> Any:
    def parse(text: str) -> Any:
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise argparse.ArgumentTypeError(f"must be JSON ({exc.msg}); got {text!r}") from None

    parse.__name__ = name
    return parse


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated numbers; got {text!r}") from None


#: Method options on the command line: (flag, option, type or None for a switch, help).
#: A method that does not take an option refuses it with a message listing its own.
_METHOD_FLAGS: tuple[tuple[str, str, Any, str], ...] = (
    ("--warm-start", "warm_start", _warm_start,
     "start of the NLP: dp, line or a waypoints JSON file; of the MIP: dp or none"),
    ("--solver", "solver", str, "backend: ipopt|sqpmethod|fatrop (ipopt), HIGHS|... (mip)"),
    ("--kinematic", "kinematic", None, "NLP: add the acceleration and turn-rate limits"),
    ("--max-iter", "max_iter", _count("--max-iter"), "NLP: iteration limit per stage"),
    ("--betas", "betas", _floats, "NLP: continuation schedule, e.g. 0.5,2,8"),
    ("--time-limit", "time_limit", _number("--time-limit", positive=True), "MIP: seconds"),
    ("--min-rate", "min_rate", _json_value("--min-rate"),
     'MIP: minimum time-averaged rates, JSON {"UE index": bps/Hz}'),
    ("--no-fly", "no_fly", _json_value("--no-fly"), "MIP: no-fly nodes, JSON [[x, y], ...]"),
    ("--max-path-length", "max_path_length", _number("--max-path-length", positive=True),
     "MIP: path length budget [m]"),
    ("--max-hover-steps", "max_hover_steps", _seed, "MIP: at most this many hover steps"),
    ("--longterm", "longterm", str, "MIP: long-term objective (pf_longterm)"),
    ("--n-tangents", "n_tangents", _count("--n-tangents"), "MIP: tangents of the log (24)"),
)  # fmt: skip


def _add_scenario_flags(parser: argparse.ArgumentParser) -> None:
    for flag, dest, kind, text in _SCENARIO_FLAGS:
        if kind is None:
            parser.add_argument(flag, dest=dest, action="store_true", default=None, help=text)
        elif isinstance(kind, tuple):
            parser.add_argument(
                flag, dest=dest, choices=[c.replace("_", "-") for c in kind], default=None,
                help=text,
            )  # fmt: skip
        else:
            parser.add_argument(flag, dest=dest, type=kind, default=None, help=text)


def _scenario_overrides(args: argparse.Namespace) -> dict[str, Any]:
    out = {}
    for _, dest, kind, _ in _SCENARIO_FLAGS:
        value = getattr(args, dest)
        if value is not None:
            out[dest] = value.replace("-", "_") if isinstance(kind, tuple) else value
    return out


def _load_scenario(args: argparse.Namespace) -> Scenario:
    if args.scenario is not None and args.seed is not None:
        raise CLIError("give a scenario file or --seed, not both")
    sc = Scenario.from_json(args.scenario) if args.scenario else make_scenario(args.seed or 0)
    overrides = _scenario_overrides(args)
    return sc.replace(**overrides) if overrides else sc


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
    sc = make_scenario(args.seed, args.layout, **params)
    sc.to_json(args.out)
    print(f"wrote {args.out}: {sc.n_mbs} MBSs, {sc.n_ue} UEs ({args.layout}, seed {args.seed})")
    return 0


def _cmd_solve(args: argparse.Namespace) -> int:
    sc = _load_scenario(args)
    options = dict(args.set or [])
    for _, dest, _, _ in _METHOD_FLAGS:
        value = getattr(args, f"opt_{dest}")
        if value is not None:
            options[dest] = None if value is _NONE else value
    res = solve(
        sc, method=args.method, objective=args.objective, T=args.T, smooth=args.smooth, **options
    )
    print(res.summary())
    if args.out:
        write_json_atomic(args.out, res.to_dict())
        print(f"wrote {args.out}")
    return 0 if res.ok else 1


def _cmd_compare(args: argparse.Namespace) -> int:
    methods = None if args.methods is None else [m for m in args.methods.split(",") if m]
    if args.networks > 1:
        if args.scenario is not None:
            raise CLIError("--networks draws seeded networks: give --seed, not a scenario file")
        overrides = _scenario_overrides(args)

        def make(seed: int) -> Scenario:
            return make_scenario(seed, **overrides)

        comps = compare_networks(
            args.networks, args.seed or 0, args.T, args.objective, methods, make=make
        )
        agg = aggregate(comps)
        first = args.seed or 0
        print(
            f"{args.networks} networks (seeds {first}..{first + args.networks - 1}), "
            f"{args.objective}, T = {args.T:g} s; gap_rel = (J - J_dp) / |J_dp|"
        )
        print(_aggregate_table(agg))
    else:
        comps = [compare(_load_scenario(args), args.T, args.objective, methods)]
        print(comps[0].table())
    paths = write_outputs(comps, args.out, figures=not args.no_figures)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0 if all(r["ok"] for c in comps for r in c.records) else 1


def _agg_cell(entry: dict[str, Any], key: str, stat: str, spec: str, width: int) -> str:
    v = entry.get(key)
    return f"{'-':>{width}}" if v is None else f"{format(v[stat], spec):>{width}}"


def _aggregate_table(agg: dict[str, dict[str, Any]]) -> str:
    head = (
        f"{'method':<16}{'ok':>7}{'gap_rel mean':>14}{'median':>10}{'worst':>10}"
        f"{'v excess':>10}{'accel max':>11}{'turn max':>10}{'time med':>10}"
    )
    lines = [head, "-" * len(head)]
    for name, e in agg.items():
        lines.append(
            f"{name:<16}{e['n_ok']:>4}/{e['n']:<2}{_agg_cell(e, 'gap_rel', 'mean', '+.3%', 14)}"
            f"{_agg_cell(e, 'gap_rel', 'median', '+.3%', 10)}"
            f"{_agg_cell(e, 'gap_rel', 'worst', '+.3%', 10)}"
            f"{_agg_cell(e, 'speed_excess', 'worst', '.3f', 10)}"
            f"{_agg_cell(e, 'max_accel', 'worst', '.2f', 11)}"
            f"{_agg_cell(e, 'max_turn_rate_deg_s', 'worst', '.1f', 10)}"
            f"{_agg_cell(e, 'solve_time_s', 'median', '.4f', 10)}"
        )
    return "\n".join(lines)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from trajopt.studies import STUDIES, SweepConfig, reproduce

    if args.cluster is not None and args.workers is not None:
        raise CLIError("--workers sizes the local cluster: give --cluster or --workers, not both")
    studies = (
        tuple(STUDIES)
        if args.studies is None
        else tuple(s.strip() for s in args.studies.split(",") if s.strip())
    )
    changes: dict[str, Any] = {"studies": studies}
    if args.networks is not None:
        changes["networks"] = args.networks
    config = SweepConfig.quick_config(**changes) if args.quick else SweepConfig(**changes)
    try:
        res, paths = reproduce(config, args.out, scheduler=args.cluster, workers=args.workers)
    except KeyboardInterrupt:
        print(
            f"trajopt: interrupted; finished runs are cached in {args.out}/cache: run the same "
            "command again to resume",
            file=sys.stderr,
        )
        return 130
    failed: dict[str, int] = {}
    for r in res.rows:
        if not r["ok"]:
            failed[r["status"]] = failed.get(r["status"], 0) + 1
    print(
        f"{res.n_tasks} runs ({res.n_unique} distinct): {res.n_cached} cached, "
        f"{res.n_submitted} computed on {res.n_workers} worker(s) in {res.elapsed_s:.1f} s"
        + (
            "; without a trajectory: " + ", ".join(f"{n} {st}" for st, n in sorted(failed.items()))
            if failed
            else ""
        )
    )
    print(f"wrote {len(paths)} files in {args.out}: report.md, runs.csv, runs.json and figures")
    return 0


_COMMANDS = {
    "scenario": _cmd_scenario,
    "solve": _cmd_solve,
    "compare": _cmd_compare,
    "reproduce": _cmd_reproduce,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit status (0 ok, 1 solver failed, 2 bad input)."""
    try:
        args = build_parser().parse_args(argv)
        return _COMMANDS[args.command](args)
    except (CLIError, TrajoptError) as exc:
        print(f"trajopt: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into a closed reader (``| head``): not an error
        return 0
    except OSError as exc:
        print(
            f"trajopt: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
            file=sys.stderr,
        )
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
