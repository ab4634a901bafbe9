r"""The report of the city study (``axis = "networks"``): its results and what it cost.

Every number comes from the sweep's rows (``runs.csv``). The study runs its variants (the DP
and its Bezier smoothing) on each of its networks at one ``T``; the section gives

* per variant, over the networks: the runs with a trajectory, the mean and 95% t-interval
  of ``J`` (the ``objective`` column, the discrete metric), of ``J`` as flown
  (``objective_continuous``), of the per-UE capacity and of the least per-UE capacity;
* the paired difference of the smoothing against the DP on the same networks,
  ``J_bezier - J_dp`` and ``c_bezier - c_dp``, with its t-interval and how many networks
  it is positive on;
* **the cost**: per variant, the median and the maximum over its runs of the wall time and
  the CPU time on the worker (``wall_time_s``, ``cpu_time_s``; the two DP rows of a network
  share one rate map and one backward recursion, each carrying half of it); per network the
  same of the sum over its runs; the peak resident memory of the worker processes
  (``peak_memory_mb``); the number of Dask workers whose rows the table holds (distinct
  ``worker`` addresses: a resumed sweep on a new ``LocalCluster`` counts its workers anew);
  and the sweep's work in all, the sum of the runs' wall times, over those workers;
* the runs without a trajectory (``refused`` by their worker's memory, or failed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trajopt.studies.definitions import Study, Variant
from trajopt.studies.engine import SweepConfig
from trajopt.studies.fleet_report import spread
from trajopt.studies.report import AXIS_SECTIONS, _Index, mean_ci, paired_ci

__all__ = ["city_section", "cost_lines"]

#: The result columns of the table: (column, heading, format, format of a paired difference).
_RESULTS: tuple[tuple[str, str, str, str], ...] = (
    ("objective", "J", ".2f", "+.2f"),
    ("objective_continuous", "J as flown", ".2f", "+.2f"),
    ("capacity", "capacity [bps/Hz]", ".5f", "+.3e"),
    ("capacity_min", "least per-UE capacity [bps/Hz]", ".5f", "+.3e"),
)


#: One line of the tables: its label, the variant and the method of its runs.
_Line = tuple[str, Variant, str]


def _lines(idx: _Index, study: Study, variants: Sequence[Variant], T: float) -> list[_Line]:
    """Each variant's own runs, then each extra row that ran (on the first variant)."""
    out = [(f"{v.label} (`{v.method}`)", v, v.method) for v in variants]
    for m in dict.fromkeys(study.extra_methods or ()):
        if idx.by.get((study.name, variants[0].name, m, study.main_n_mbs, T)):
            out.append((f"`{m}` (extra row)", variants[0], m))
    return out


def _runs(idx: _Index, study: Study, line: _Line, T: float) -> dict[int, dict[str, Any]]:
    return idx.by.get((study.name, line[1].name, line[2], study.main_n_mbs, T), {})


def _seconds(values: Sequence[float]) -> str:
    s = spread(values)
    return "-" if s.n == 0 else f"{s.median:.2f} / {s.hi:.2f}"


def cost_lines(rows: Sequence[dict[str, Any]], labels: dict[str, str]) -> list[str]:
    """The cost table and sentences of ``rows`` (runs of one study, one per computation),
    ``labels`` naming each method: per method and per network, the median / max wall and CPU
    time [s]; the peak memory; the workers."""
    timed = [r for r in rows if r.get("wall_time_s") is not None]
    if not timed:
        return ["No run has its time recorded yet."]
    out = [
        "| runs of | runs | wall [s] median / max | CPU [s] median / max | peak memory [MiB] |",
        "|---|---|---|---|---|",
    ]

    def line(what: str, group: Sequence[dict[str, Any]], wall: list[float], cpu: list[float]
             ) -> str:  # fmt: skip
        peaks = [float(r["peak_memory_mb"]) for r in group if r.get("peak_memory_mb") is not None]
        peak = f"{max(peaks):.0f}" if peaks else "-"
        return f"| {what} | {len(wall)} | {_seconds(wall)} | {_seconds(cpu)} | {peak} |"

    for method, label in labels.items():
        group = [r for r in timed if r["method"] == method]
        if group:
            wall = [float(r["wall_time_s"]) for r in group]
            cpu = [float(r["cpu_time_s"]) for r in group if r.get("cpu_time_s") is not None]
            out.append(line(label, group, wall, cpu))
    by_net: dict[int, list[dict[str, Any]]] = {}
    for r in timed:
        by_net.setdefault(int(r["seed"]), []).append(r)
    wall = [sum(float(r["wall_time_s"]) for r in g) for g in by_net.values()]
    cpu = [sum(float(r["cpu_time_s"] or 0.0) for r in g) for g in by_net.values()]
    out.append(line("a network (its runs summed)", timed, wall, cpu))
    per_worker: dict[str, list[dict[str, Any]]] = {}
    for r in timed:
        per_worker.setdefault(str(r.get("worker") or ""), []).append(r)
    workers = sorted(w for w in per_worker if w)
    total = sum(float(r["wall_time_s"]) for r in timed)
    cpu_total = sum(float(r["cpu_time_s"] or 0.0) for r in timed)
    out += [
        "",
        f"- Workers: the rows were computed by {len(workers)} Dask worker process(es) "
        "(distinct addresses; a resumed sweep's new cluster counts anew)"
        + (
            ": " + ", ".join(f"`{w}` {len(per_worker[w])} runs" for w in workers)
            if workers
            else " (none: in-process)"
        )
        + f". {len(by_net)} network(s) timed: {total:.1f} s of worker wall time and "
        f"{cpu_total:.1f} s of CPU in all ({total / len(by_net):.1f} s and "
        f"{cpu_total / len(by_net):.1f} s a network).",
    ]
    return out


def _results(idx: _Index, study: Study, lines: Sequence[_Line], T: float) -> list[str]:
    head = " | ".join(h for _, h, *_ in _RESULTS)
    out = [f"| runs of | ok / runs | {head} |", "|---|---|" + "---|" * len(_RESULTS)]
    for line in lines:
        runs = _runs(idx, study, line, T)
        ok = sum(bool(r["ok"]) for r in runs.values())
        key = (study.name, line[1].name, line[2], study.main_n_mbs, T)
        cells = [mean_ci(idx.values(key, c).values()).fmt(f) for c, _, f, _ in _RESULTS]
        out.append(f"| {line[0]} | {ok} / {len(runs)} | " + " | ".join(cells) + " |")
    return out


def _paired(idx: _Index, study: Study, variants: Sequence[Variant], T: float) -> list[str]:
    """Sentences: each variant after the first against the first, paired on networks."""
    if len(variants) < 2:
        return []
    base, out = variants[0], []
    for v in variants[1:]:
        for column, what, _, f in _RESULTS[:3]:
            mine = idx.values((study.name, v.name, v.method, study.main_n_mbs, T), column)
            ref = idx.values((study.name, base.name, base.method, study.main_n_mbs, T), column)
            common = sorted(set(mine) & set(ref))
            if not common:
                continue
            d = paired_ci(mine, ref)
            rel = mean_ci((mine[s] - ref[s]) / abs(ref[s]) for s in common if ref[s])
            above = sum(mine[s] > ref[s] for s in common)
            sure = (
                "no interval (one network)"
                if not math.isfinite(d.lo)
                else ("excludes 0" if d.excludes_zero() else "includes 0")
            )
            out.append(
                f"{v.label} - {base.label}, {what}: {d.fmt(f)} ({sure}), relative "
                f"{rel.fmt('+.4%')}; higher on {above} of {len(common)} network(s)"
            )
    return out


def _failures(idx: _Index, study: Study, lines: Sequence[_Line], T: float) -> list[str]:
    out = []
    for line in lines:
        bad: dict[str, list[dict[str, Any]]] = {}
        for r in _runs(idx, study, line, T).values():
            if not r["ok"]:
                bad.setdefault(str(r["status"]), []).append(r)
        for status, rs in sorted(bad.items()):
            why = (rs[0].get("error") or "").replace("|", "/")[:300]
            out.append(f"{line[0]}: {len(rs)} run(s) {status}" + (f": {why}" if why else ""))
    return out


def city_section(idx: _Index, study: Study, config: SweepConfig, out_dir: Path
                 ) -> tuple[list[str], list[Path]]:  # fmt: skip
    """The report's section of the city study: its markdown lines (no figures)."""
    variants = study.run_variants(config.quick)
    T = study.main_t(config.t_main)
    n_ue = study.run_n_ue(config.n_ue, config.quick)
    fields = study.scenario_fields(variants[0])
    lines = _lines(idx, study, variants, T)
    md = [
        f"Every network: `make_scenario(seed, 'fixed', n_mbs={study.main_n_mbs}, "
        f"n_ue={n_ue}, ...)` with "
        + ", ".join(f"`{k}={val}`" for k, val in sorted(fields.items()))
        + f"; T = {T:g} s, objective `{variants[0].objective}`; {config.networks} network(s) "
        f"(seeds {config.seeds[0]}..{config.seeds[-1]})"
        + (", the quick form" if config.quick else "")
        + ".",
        "",
        "Results, mean [95% t-interval] over the networks with a trajectory:",
        "",
        *_results(idx, study, lines, T),
        "",
    ]
    reading = _paired(idx, study, variants, T) + _failures(idx, study, lines, T)
    if reading:
        md += ["Paired on the same networks (and runs without a trajectory):", ""]
        md += [f"- {s}" for s in reading] + [""]
    rows = list({r["key"]: r for ln in lines for r in _runs(idx, study, ln, T).values()}.values())
    labels = {m: label for label, _, m in lines}
    md += ["Cost on the workers:", "", *cost_lines(rows, labels)]
    return [*md, ""], []


AXIS_SECTIONS["networks"] = city_section
