"""The report of a sweep: curves, area under the coverage curve, paired statistics, a markdown table, plots.

Definitions (every figure is per rig; rows with ``error`` are counted but left out of the statistics):

- **coverage curve** of a run: its coverage after views 1..N. A view whose coverage was not measured
  (None) takes the previous view's value (0 before the first), and a run shorter than N views carries its
  last coverage forward (it stopped: its model no longer changes).
- **AUC** (area under the coverage curve over views 1..``views``, default 20): the trapezoid rule over the
  ``views`` points with unit spacing, divided by the number of intervals (``views`` - 1), so it lies in
  [0, 1] (1: full coverage from the first view on). Per strategy: mean ± sample std over its runs (every
  object and seed).
- **curves** (``coverage_vs_views.png``, ``coverage_vs_cost.png``): per strategy the mean over its runs
  and a band of ± 1 sample std (clipped to [0, 1]). Against motion cost, each run's coverage is a step
  function of its cumulative cost (0 before its first view, its last coverage after its last view),
  sampled on 101 points from 0 to the largest cost of the rig's runs. Units: the rig's ``motion_unit``.
- **paired statistics** for every pair of strategies (A, B) of a rig, over the (object, seed) pairs both
  ran: the mean of AUC(A) - AUC(B), A's wins / ties / losses, and the two-sided Wilcoxon signed-rank
  p-value (``scipy.stats.wilcoxon``, zero differences dropped); where every difference is zero the
  p-value is 1, where there is no pair it is nan.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "AUC_VIEWS",
    "auc",
    "cost_curve",
    "coverage_curve",
    "paired_stats",
    "rig_summary",
    "wilcoxon_p",
    "write_report",
]

AUC_VIEWS = 20
"""Views 1..20: the span of the area under the coverage curve."""


def coverage_curve(row: dict[str, Any], n: int) -> np.ndarray:
    """The run's coverage after views 1..``n`` (module docstring: unmeasured views and short runs)."""
    values = list(row.get("coverage") or [])[:n]
    out, last = np.zeros(n), 0.0
    for k in range(n):
        if k < len(values) and values[k] is not None and math.isfinite(values[k]):
            last = float(values[k])
        out[k] = last
    return out


def auc(curve: np.ndarray) -> float:
    """Trapezoid area under ``curve`` (unit spacing) divided by its number of intervals: in [0, 1] for a
    coverage curve. A single point is its own value."""
    c = np.asarray(curve, np.float64)
    if c.size == 1:
        return float(c[0])
    return float(np.sum(0.5 * (c[:-1] + c[1:])) / (c.size - 1))


def cost_curve(row: dict[str, Any], grid: np.ndarray) -> np.ndarray:
    """The run's coverage at each cumulative motion cost of ``grid`` (a step function: module docstring)."""
    costs = [c for c in (row.get("motion_cost") or []) if c is not None]
    cover = coverage_curve(row, len(costs)) if costs else np.zeros(0)
    out = np.zeros(len(grid))
    if not costs:
        return out
    index = np.searchsorted(np.asarray(costs, np.float64), grid, side="right") - 1
    out[index >= 0] = cover[index[index >= 0]]
    return out


def wilcoxon_p(differences) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired ``differences`` (zeros dropped); 1 where all are
    zero, nan where there are none."""
    d = np.asarray([x for x in differences if x is not None and math.isfinite(x)], np.float64)
    if d.size == 0:
        return math.nan
    if not np.any(d != 0):
        return 1.0
    from scipy.stats import wilcoxon

    try:
        return float(wilcoxon(d).pvalue)  # type: ignore[attr-defined]
    except ValueError:
        return math.nan


def paired_stats(auc_a: dict, auc_b: dict) -> dict[str, Any]:
    """A against B over their common keys ((object, seed) -> AUC): pairs, mean difference A - B, wins,
    ties, losses and the Wilcoxon p-value."""
    keys = sorted(set(auc_a) & set(auc_b), key=str)
    d = np.array([auc_a[k] - auc_b[k] for k in keys], np.float64)
    return dict(
        pairs=len(keys),
        mean_difference=float(d.mean()) if d.size else math.nan,
        wins=int(np.sum(d > 0)),
        ties=int(np.sum(d == 0)),
        losses=int(np.sum(d < 0)),
        p=wilcoxon_p(d),
    )


def _mean_std(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _order(rows: list[dict], key: str) -> list:
    return list(dict.fromkeys(r[key] for r in rows))


def rig_summary(rows: list[dict[str, Any]], views: int = AUC_VIEWS) -> dict[str, Any]:
    """The statistics of one rig's rows: per strategy the AUC, coverage at views 5/10/``views``, final
    figures, views, cost and decision time; per pair of strategies :func:`paired_stats`."""
    ok = [r for r in rows if "error" not in r]
    strategies = _order(ok, "strategy")
    aucs = {
        s: {(r["object"], r["seed"]): auc(coverage_curve(r, views)) for r in ok if r["strategy"] == s}
        for s in strategies
    }
    per_strategy = {}
    for s in strategies:
        mine = [r for r in ok if r["strategy"] == s]
        curves = np.array([coverage_curve(r, views) for r in mine])
        final = lambda k, mine=mine: _mean_std((r.get("final") or {}).get(k) for r in mine)[0]
        per_strategy[s] = dict(
            runs=len(mine),
            auc=_mean_std(aucs[s].values()),
            coverage_at={k: float(curves[:, k - 1].mean()) for k in sorted({min(5, views), min(10, views), views})},
            final_coverage=final("coverage"),
            fscore_2mm=final("fscore_2mm"),
            fscore_5mm=final("fscore_5mm"),
            views=_mean_std(r.get("views", 0) for r in mine)[0],
            motion_cost=_mean_std((r.get("motion_cost") or [0.0])[-1] for r in mine)[0],
            decision_s=_mean_std(x for r in mine for x in (r.get("decision_s") or []))[0],
        )
    pairs = [dict(a=a, b=b, **paired_stats(aucs[a], aucs[b])) for a, b in itertools.combinations(strategies, 2)]
    unit = next((r.get("motion_unit") for r in ok if r.get("motion_unit")), "")
    return dict(runs=len(rows), errors=len(rows) - len(ok), strategies=per_strategy, pairs=pairs, motion_unit=unit)


def _fmt(x: float, spec: str = ".3f") -> str:
    return "—" if x is None or not math.isfinite(x) else format(x, spec)


def _rig_markdown(rig: str, s: dict[str, Any], views: int) -> list[str]:
    unit = f" ({s['motion_unit']})" if s["motion_unit"] else ""
    at = sorted({k for st in s["strategies"].values() for k in st["coverage_at"]})
    lines = [f"## Rig `{rig}`", "", f"{s['runs']} runs, {s['errors']} with errors (left out).", ""]
    head = (
        f"| strategy | runs | AUC 1–{views} (mean ± std) | "
        + " | ".join(f"coverage @{k}" for k in at)
        + f" | final coverage | F@2mm | F@5mm | views | motion cost{unit} | decision s/view |"
    )
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for name, st in sorted(s["strategies"].items(), key=lambda kv: -np.nan_to_num(kv[1]["auc"][0], nan=-1)):
        m, sd = st["auc"]
        cells = [
            name,
            str(st["runs"]),
            f"{_fmt(m)} ± {_fmt(sd)}",
            *(_fmt(st["coverage_at"][k]) for k in at),
            _fmt(st["final_coverage"]),
            _fmt(st["fscore_2mm"]),
            _fmt(st["fscore_5mm"]),
            _fmt(st["views"], ".1f"),
            _fmt(st["motion_cost"], ".2f"),
            _fmt(st["decision_s"], ".2f"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if s["pairs"]:
        lines += ["", f"Paired over (object, seed): AUC 1–{views} of A minus B, two-sided Wilcoxon signed-rank.", ""]
        lines += [
            "| A | B | pairs | mean AUC(A) − AUC(B) | A wins / ties / losses | Wilcoxon p |",
            "|---|---|---|---|---|---|",
        ]
        for p in s["pairs"]:
            lines.append(
                f"| {p['a']} | {p['b']} | {p['pairs']} | {_fmt(p['mean_difference'], '+.4f')} | "
                f"{p['wins']} / {p['ties']} / {p['losses']} | {_fmt(p['p'], '.3g')} |"
            )
    return lines + [""]


def _band(ax, x, curves: np.ndarray, label: str, color) -> None:
    mean = curves.mean(axis=0)
    std = curves.std(axis=0, ddof=1) if len(curves) > 1 else np.zeros_like(mean)
    ax.plot(x, mean, label=label, color=color, lw=1.5)
    ax.fill_between(x, np.clip(mean - std, 0, 1), np.clip(mean + std, 0, 1), color=color, alpha=0.15, lw=0)


def _plots(by_rig: dict[str, list[dict]], out: Path, strategies: list[str]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {s: plt.get_cmap("tab10")(k % 10) for k, s in enumerate(strategies)}
    written = []
    for name, x_label in (("coverage_vs_views.png", "views"), ("coverage_vs_cost.png", "cumulative motion cost")):
        fig, axes = plt.subplots(1, len(by_rig), figsize=(6 * len(by_rig), 4.5), squeeze=False)
        for ax, (rig, rows) in zip(axes[0], by_rig.items()):
            ok = [r for r in rows if "error" not in r]
            n = max([int(r.get("views", 0)) for r in ok] + [1])
            top = max([(r.get("motion_cost") or [0.0])[-1] or 0.0 for r in ok] + [1e-9])
            x = np.arange(1, n + 1) if name == "coverage_vs_views.png" else np.linspace(0.0, top, 101)
            for s in _order(ok, "strategy"):
                mine = [r for r in ok if r["strategy"] == s]
                curve = coverage_curve if name == "coverage_vs_views.png" else cost_curve
                arg = n if name == "coverage_vs_views.png" else x
                _band(ax, x, np.array([curve(r, arg) for r in mine]), s, colors[s])  # type: ignore[arg-type]
            unit = next((r.get("motion_unit") for r in ok if r.get("motion_unit")), "")
            ax.set(title=f"rig {rig}", xlabel=f"{x_label}{f' ({unit})' if unit and 'cost' in x_label else ''}")
            ax.set(ylabel="coverage", ylim=(0, 1.02))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)
    return written


def write_report(rows: list[dict[str, Any]], out_dir: str | Path, *, views: int = AUC_VIEWS) -> dict[str, Any]:
    """Write ``report.md``, ``report.json`` (the statistics) and the plots ``coverage_vs_views.png`` and
    ``coverage_vs_cost.png`` (one panel per rig, one line per strategy) into ``out_dir``; return the
    statistics (rig -> :func:`rig_summary`). Definitions: module docstring."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if views < 2:
        raise ValueError(f"views must be at least 2 for an area under the curve, got {views!r}")
    by_rig: dict[str, list[dict]] = {}
    for r in rows:
        by_rig.setdefault(r["rig"], []).append(r)
    summary = {rig: rig_summary(rs, views) for rig, rs in by_rig.items()}
    lines = [
        "# nbvjax bench",
        "",
        f"{len(rows)} runs: {len(_order(rows, 'object'))} objects × {len(_order(rows, 'strategy'))} strategies × "
        f"{len(_order(rows, 'seed'))} seeds × {len(by_rig)} rigs. AUC: area under the coverage curve over views "
        f"1–{views} (trapezoids / {views - 1}; a shorter run carries its last coverage forward), mean ± sample std "
        "over objects and seeds. Plots: mean ± 1 std.",
        "",
    ]
    for rig, s in summary.items():
        lines += _rig_markdown(rig, s, views)
    if rows:
        names = _plots(by_rig, out, _order(rows, "strategy"))
        lines += [f"![{name[:-4].replace('_', ' ')}]({name})" for name in names]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps(_jsonable(summary), indent=1) + "\n")
    return summary


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value
