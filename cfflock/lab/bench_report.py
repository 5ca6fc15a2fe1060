"""The bench's aggregates, tables (CSV, markdown, rich) and the paper's qualitative claims, from result rows."""

from __future__ import annotations

import csv
import statistics
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cfflock.lab.bench import CONTROLLERS
from cfflock.vocab import METRIC_RULES

#: row key (min_dist_min, ...) -> its rule
RULE_OF_KEY = {r.summary_key: r for r in METRIC_RULES}

CELL_KEYS = ("variant", "obstacles", "drones", "llc", "controller")


def _viol(metric: str, value: float | None, thr: float | None) -> bool:
    """`metric` is a row key such as min_dist_min."""
    return RULE_OF_KEY[metric].violated(value, thr)


def aggregate(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per cell: median and worst over seeds of each metric, plus how many runs violated each threshold.

    A metric is None in a run where it is undefined (clear_obj without obstacles); such runs are left out of
    that metric's median/worst. `viol_runs_*` counts runs with at least one violating tick in the window.
    """
    cells: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault(tuple(r[k] for k in CELL_KEYS), []).append(r)
    out = []
    for key, rs in cells.items():
        agg: dict[str, Any] = dict(zip(CELL_KEYS, key, strict=True))
        agg["runs"] = len(rs)
        agg["seeds"] = sorted(r["seed"] for r in rs)
        agg["errors"] = sum(r["outcome"] == "error" for r in rs)
        agg["aborted"] = sum(r["outcome"] == "aborted" for r in rs)
        for rule in METRIC_RULES:
            metric, thr_name, below = rule.summary_key, rule.threshold, rule.below_is_bad
            vals = [r[metric] for r in rs if r.get(metric) is not None]
            thr = next((r[thr_name] for r in rs if r.get(thr_name) is not None), None)
            agg[thr_name] = thr
            agg[f"{metric}_median"] = statistics.median(vals) if vals else None
            agg[f"{metric}_worst"] = (min(vals) if below else max(vals)) if vals else None
            agg[f"{metric}_best"] = (max(vals) if below else min(vals)) if vals else None
            agg[f"viol_runs_{thr_name}"] = sum(int(r.get(f"viol_{thr_name}") or 0) > 0 for r in rs)
        out.append(agg)
    return out


def _fmt(metric: str, value: float | None, thr: float | None, mark: str = " ✗") -> str:
    if value is None:
        return "—"
    s = f"{value:.3f}"
    return s + mark if thr is not None and _viol(metric, value, thr) else s


AGG_COLUMNS = [
    ("variant", "variant"), ("obstacles", "obst"), ("drones", "N"), ("llc", "LLC"), ("controller", "ctrl"),
    ("runs", "runs"),
    ("min_dist_min_median", "dist_min med"), ("min_dist_min_worst", "dist_min worst"),
    ("max_comp_max_median", "comp_max med"), ("max_comp_max_worst", "comp_max worst"),
    ("min_clear_obj_median", "clear_obj med"), ("min_clear_obj_worst", "clear_obj worst"),
    ("viol_runs_dist_thr", "runs<dist_thr"), ("viol_runs_comp_thr", "runs>comp_thr"),
    ("viol_runs_clear_thr", "runs<clear_thr"), ("aborted", "aborted"), ("errors", "errors"),
]


def _cell_text(agg: dict[str, Any], col: str, mark: str = " ✗") -> str:
    for rule in METRIC_RULES:
        if col.startswith(rule.summary_key + "_"):
            return _fmt(rule.summary_key, agg[col], agg[rule.threshold], mark)
    return str(agg[col])


def write_csv(path: Path, aggs: list[dict[str, Any]]) -> None:
    cols = [c for c, _ in AGG_COLUMNS] + ["dist_thr", "comp_thr", "clear_thr", "seeds"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for a in aggs:
            w.writerow(["" if a[c] is None else (" ".join(map(str, a[c])) if c == "seeds" else a[c]) for c in cols])


def markdown_table(aggs: list[dict[str, Any]]) -> str:
    """Aggregate table as GitHub markdown; violating values are bold and marked ✗."""
    cols = [(c, h) for c, h in AGG_COLUMNS if not (c == "variant" and len({a["variant"] for a in aggs}) <= 1)]
    lines = ["| " + " | ".join(h for _, h in cols) + " |",
             "|" + "|".join("---" if c in CELL_KEYS else "---:" for c, _ in cols) + "|"]
    for a in aggs:
        cells = []
        for c, _ in cols:
            t = _cell_text(a, c)
            cells.append(f"**{t}**" if t.endswith("✗") else t)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def rich_table(aggs: list[dict[str, Any]], title: str):
    from rich.table import Table

    cols = [(c, h) for c, h in AGG_COLUMNS if not (c == "variant" and len({a["variant"] for a in aggs}) <= 1)]
    t = Table(title=title, box=None, header_style="bold")
    for c, h in cols:
        t.add_column(h, justify="left" if c in CELL_KEYS else "right")
    for a in aggs:
        cells = []
        for c, _ in cols:
            s = _cell_text(a, c)
            if s.endswith("✗"):
                s = f"[red]{s}[/red]"
            elif c.startswith("viol_runs_") and a[c]:
                s = f"[yellow]{s}[/yellow]"
            cells.append(s)
        t.add_row(*cells)
    return t


def _scen(a: dict[str, Any]) -> str:
    return f"{a['obstacles']} obs/{a['drones']} dr/LLC {a['llc']}"


def check_claims(aggs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The qualitative claims of spc-notes §6.2 (pass criteria: 1, 3, 4 on the median; 2 as an ordering).

    Evaluated per variant on whatever cells the bench ran, so a reduced sweep grid is judged on its own cells.
    Returns one dict per (variant, claim): holds (True/False/None = not evaluable), summary, evidence.
    """
    out: list[dict[str, Any]] = []
    variants = list(dict.fromkeys(a["variant"] for a in aggs))
    for v in variants:
        cells = [a for a in aggs if a["variant"] == v]
        spc = [a for a in cells if a["controller"] == "spc"]
        pfc = [a for a in cells if a["controller"] == "pfc"]

        def add(n: int, holds: bool | None, summary: str, evidence: str, v: str = v) -> None:
            out.append({"variant": v, "claim": n, "holds": holds, "summary": summary, "evidence": evidence})

        bad = [a for a in spc if _viol("min_dist_min", a["min_dist_min_median"], a["dist_thr"])]
        worst = [a for a in spc if a["viol_runs_dist_thr"]]
        add(1, (len(bad) <= 1) if spc else None, "SPC meets dist_thr in every scenario but at most one (median)",
            f"{len(bad)}/{len(spc)} SPC cells with median min dist_min < dist_thr"
            + (f" ({', '.join(_scen(a) for a in bad)})" if bad else "")
            + f"; {sum(a['viol_runs_dist_thr'] for a in spc)}/{sum(a['runs'] for a in spc)} SPC runs violate it"
            + (f" (in {', '.join(_scen(a) for a in worst)})" if worst else ""))

        parts, ok2 = [], bool(spc and pfc)
        obst = sorted({a["obstacles"] for a in cells if a["obstacles"] > 0})
        pfc_by_llc: dict[str, int] = {}
        for llc in sorted({a["llc"] for a in cells}):
            counts = {}
            for ctrl in CONTROLLERS:
                cs = [a for a in cells if a["llc"] == llc and a["controller"] == ctrl and a["obstacles"] > 0]
                counts[ctrl] = (sum(a["viol_runs_dist_thr"] for a in cs), sum(a["viol_runs_clear_thr"] for a in cs),
                                sum(a["runs"] for a in cs))
            (sd, sc, sn), (pd, pc, pn) = counts["spc"], counts["pfc"]
            pfc_by_llc[llc] = pd + pc
            ok2 = ok2 and sn > 0 and pn > 0 and pd + pc > sd + sc
            parts.append(f"LLC {llc}: runs violating dist_thr / clear_thr — SPC {sd}/{sn}, {sc}/{sn}; "
                         f"PFC {pd}/{pn}, {pc}/{pn}")
        b_worse = pfc_by_llc.get("B", 0) > pfc_by_llc.get("A", 0) if {"A", "B"} <= set(pfc_by_llc) else None
        if b_worse is not None:
            parts.append(f"PFC with LLC B {'worse' if b_worse else 'NOT worse'} than with LLC A "
                         f"({pfc_by_llc['B']} vs {pfc_by_llc['A']} violations)")
        testable = bool(obst and spc and pfc and b_worse is not None)  # both LLCs are part of the claim
        add(2, (ok2 and bool(b_worse)) if testable else None,
            "in obstacle scenarios PFC violates dist_thr/clear_thr more often than SPC, for both LLCs, worse with B",
            "; ".join(parts + ([] if testable or not obst else ["needs SPC and PFC runs with both LLC A and B"]))
            if obst else "no obstacle scenarios in this bench")

        s3 = [a for a in spc if a["obstacles"] == 3]
        bad3 = [a for a in s3 if _viol("min_clear_obj", a["min_clear_obj_median"], a["clear_thr"])]
        s11 = [a for a in spc if a["obstacles"] == 11]
        bad11 = [a for a in s11 if _viol("min_clear_obj", a["min_clear_obj_median"], a["clear_thr"])]
        ev = (f"3 obstacles: {len(bad3)}/{len(s3)} SPC cells with median min clear_obj < clear_thr"
              + (f" ({', '.join(_scen(a) for a in bad3)})" if bad3 else "")
              + f", {sum(a['viol_runs_clear_thr'] for a in s3)}/{sum(a['runs'] for a in s3)} runs violate it")
        if s11:
            ev += (f"; 11 obstacles (violation allowed with LLC A): {len(bad11)}/{len(s11)} cells on the median"
                   + (f" ({', '.join(_scen(a) for a in bad11)})" if bad11 else "")
                   + f", {sum(a['viol_runs_clear_thr'] for a in s11)}/{sum(a['runs'] for a in s11)} runs")
        b11 = [a for a in bad11 if a["llc"] == "B"]
        add(3, (not bad3 and not b11) if s3 or s11 else None,
            "SPC keeps clear_thr with 3 obstacles (median); with 11 only LLC A may violate it", ev)

        bad4 = [a for a in spc if _viol("max_comp_max", a["max_comp_max_median"], a["comp_thr"])]
        wmax = max((a["max_comp_max_worst"] for a in spc if a["max_comp_max_worst"] is not None), default=None)
        pmax = max((a["max_comp_max_worst"] for a in pfc if a["max_comp_max_worst"] is not None), default=None)
        add(4, (not bad4) if spc else None, "SPC keeps comp_max below comp_thr everywhere (median)",
            f"{len(bad4)}/{len(spc)} SPC cells with median max comp_max > comp_thr; worst SPC run "
            + ("—" if wmax is None else f"{wmax:.2f} m") + ", worst PFC run " + ("—" if pmax is None else
                                                                                  f"{pmax:.2f} m")
            + f"; {sum(a['viol_runs_comp_thr'] for a in spc)} SPC / {sum(a['viol_runs_comp_thr'] for a in pfc)} "
              "PFC runs exceed it")
    return out


def claims_markdown(aggs: list[dict[str, Any]]) -> str:
    lines = ["| variant | claim | holds | evidence |", "|---|---|---|---|"]
    for c in check_claims(aggs):
        holds = {True: "yes", False: "**no**", None: "not tested"}[c["holds"]]
        lines.append(f"| {c['variant']} | ({c['claim']}) {c['summary']} | {holds} | {c['evidence']} |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------- any controllers
def _beats(metric: str, a: float | None, b: float | None) -> bool:
    """a strictly better than b on the median (None never is)."""
    if a is None or b is None:
        return False
    return a > b if RULE_OF_KEY[metric].below_is_bad else a < b


def compare_markdown(aggs: list[dict[str, Any]]) -> str:
    """Every controller of the bench on the claims' metrics, and against SPC cell by cell (docs/results.md).

    Per controller: cells whose median is past a threshold, runs with a violating tick, the worst run, and in
    how many cells its median beats SPC's. Then, per obstacle set and LLC, the runs violating dist_thr /
    clear_thr (claim 2's ordering, for every controller)."""
    lines: list[str] = []
    for v in dict.fromkeys(a["variant"] for a in aggs):
        cells = [a for a in aggs if a["variant"] == v]
        ctls = list(dict.fromkeys(a["controller"] for a in cells))
        spc = {(a["obstacles"], a["drones"], a["llc"]): a for a in cells if a["controller"] == "spc"}
        head = f"variant {v}: " if len({a["variant"] for a in aggs}) > 1 else ""
        lines += [f"{head}medians past the threshold (cells), runs with a violating tick, worst run; 'beats SPC': "
                  "cells where the median is strictly better than SPC's", "",
                  "| ctrl | runs | cells past dist/comp/clear | runs past dist/comp/clear | worst dist_min | "
                  "worst comp_max | worst clear_obj | beats SPC dist/comp/clear |",
                  "|---|---:|---|---|---:|---:|---:|---|"]
        for c in ctls:
            cs = [a for a in cells if a["controller"] == c]
            past, runs, worst, beats = [], [], [], []
            for rule in METRIC_RULES:
                k, thr = rule.summary_key, rule.threshold
                have = [a for a in cs if a[f"{k}_median"] is not None]
                past.append(f"{sum(_viol(k, a[f'{k}_median'], a[thr]) for a in have)}/{len(have)}")
                runs.append(str(sum(a[f"viol_runs_{thr}"] for a in cs)))
                ws = [a[f"{k}_worst"] for a in have]
                w = (min(ws) if rule.below_is_bad else max(ws)) if ws else None
                thr_v = next((a[thr] for a in have), None)
                worst.append(_fmt(k, w, thr_v))
                pairs = [(a, spc[(a["obstacles"], a["drones"], a["llc"])]) for a in have
                         if (a["obstacles"], a["drones"], a["llc"]) in spc and
                         spc[(a["obstacles"], a["drones"], a["llc"])][f"{k}_median"] is not None]
                beats.append("—" if c == "spc" else
                             f"{sum(_beats(k, a[f'{k}_median'], b[f'{k}_median']) for a, b in pairs)}/{len(pairs)}")
            shown = " | ".join(f"**{w}**" if w.endswith("✗") else w for w in worst)
            lines.append(f"| {c} | {sum(a['runs'] for a in cs)} | {' / '.join(past)} | {' / '.join(runs)} | "
                         f"{shown} | {' / '.join(beats)} |")
        lines += ["", "runs violating dist_thr / clear_thr (of runs) per obstacle set and LLC", "",
                  "| obst | LLC | " + " | ".join(ctls) + " |", "|---|---|" + "---|" * len(ctls)]
        for o in sorted({a["obstacles"] for a in cells}):
            for llc in sorted({a["llc"] for a in cells}):
                row = []
                for c in ctls:
                    cs = [a for a in cells if a["controller"] == c and a["obstacles"] == o and a["llc"] == llc]
                    n = sum(a["runs"] for a in cs)
                    row.append(f"{sum(a['viol_runs_dist_thr'] for a in cs)} / "
                               f"{sum(a['viol_runs_clear_thr'] for a in cs)} ({n})" if cs else "—")
                lines.append(f"| {o} | {llc} | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)
