"""The report of ``sbw-fusion sweep``: ``report.md`` and plots of the error against the swept
parameters (lines per parameter, a heat map over the first two grid parameters)."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

from ..cosim.results import atomic_write
from .report import _save, _table

METHOD_ORDER = ("dr", "do", "fusion_paper", "fusion", "oracle")
COLORS = {"dr": "tab:blue", "do": "tab:orange", "fusion_paper": "tab:olive", "fusion": "tab:green",
          "oracle": "tab:purple"}
#: the worst runs listed in the report, per metric
WORST = 10


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name)


def _ok_rows(result) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(params, metric row) of every successful run."""
    out = []
    for run in result.runs:
        rec = result.records[run.run_id]
        if rec.get("status") == "ok":
            out += [(run.params, row) for row in rec.get("rows") or []]
    return out


def _mean_by(rows, key: str, metric: str) -> dict[str, dict[Any, float]]:
    """method -> value of ``key`` -> mean of ``metric`` over the runs with that value."""
    acc: dict[str, dict[Any, list[float]]] = defaultdict(lambda: defaultdict(list))
    for params, row in rows:
        if row.get(metric) is not None and key in params:
            acc[row["method"]][params[key]].append(float(row[metric]))
    return {m: {v: sum(x) / len(x) for v, x in sorted(d.items())} for m, d in acc.items()}


def _methods(present) -> list[str]:
    return [m for m in METHOD_ORDER if m in present] + sorted(set(present) - set(METHOD_ORDER))


def _line_plot(rows, key: str, path: Path, label: str) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    means = _mean_by(rows, key, "rmse")
    if not means or not _numeric([v for d in means.values() for v in d]):
        return False
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for m in _methods(means):
        xs, ys = zip(*means[m].items(), strict=True)
        ax.plot(xs, ys, "o-", color=COLORS.get(m), label=m)
    ax.set_xlabel(label)
    ax.set_ylabel("RMSE (N.m), mean over the other parameters")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)
    return True


def _scatter(rows, key: str, path: Path, label: str) -> bool:
    """RMSE of each method against a drawn (continuous) parameter, one point per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for params, row in rows:
        if key in params and row.get("rmse") is not None:
            points[row["method"]].append((float(params[key]), float(row["rmse"])))
    if not points:
        return False
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for m in _methods(points):
        xs, ys = zip(*points[m], strict=True)
        ax.plot(xs, ys, "o", ms=4, color=COLORS.get(m), label=m)
    ax.set_xlabel(f"{label}, drawn")
    ax.set_ylabel("RMSE (N.m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)
    return True


def _heat_map(rows, kx: str, ky: str, path: Path, labels: dict[str, str]) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    xs = sorted({p[kx] for p, _ in rows})
    ys = sorted({p[ky] for p, _ in rows})
    cells: dict[str, dict[tuple[Any, Any], list[float]]] = defaultdict(lambda: defaultdict(list))
    for p, row in rows:
        cells[row["method"]][p[kx], p[ky]].append(float(row["rmse"]))
    if "fusion" not in cells:
        return False
    panels = [("fusion RMSE (N.m)", "fusion", None)]
    if "do" in cells and "dr" in cells:
        panels.append(("fusion RMSE minus the better of DR and DO (N.m); < 0: fusion better", "fusion", "best"))
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.2), constrained_layout=True, squeeze=False)
    for ax, (title, method, mode) in zip(axes[0], panels, strict=True):
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                f = cells[method].get((x, y))
                if not f:
                    continue
                value = sum(f) / len(f)
                if mode == "best":
                    others = [cells[m].get((x, y)) for m in ("dr", "do")]
                    if not all(others):
                        continue
                    value -= min(sum(o) / len(o) for o in others)
                grid[i, j] = value
        if mode == "best":
            lim = float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 1.0
            image = ax.imshow(grid, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
        else:
            image = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
        norm = image.norm
        for i in range(len(ys)):
            for j in range(len(xs)):
                if math.isfinite(grid[i, j]):
                    level = float(norm(grid[i, j]))
                    light = abs(level - 0.5) < 0.3 if mode == "best" else level > 0.6
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=8,
                            color="k" if light else "w")
        ax.set_xticks(range(len(xs)), [f"{x:g}" if isinstance(x, float) else str(x) for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:g}" if isinstance(y, float) else str(y) for y in ys])
        ax.set_xlabel(labels.get(kx, kx))
        ax.set_ylabel(labels.get(ky, ky))
        ax.set_title(title, fontsize=9)
        fig.colorbar(image, ax=ax, label="N.m")
    _save(fig, path)
    return True


def write_sweep_report(sweep, result) -> Path:
    """``DIR/report.md`` with the sweep's summary, failures, mean metrics and plots."""
    out = result.out
    rows = _ok_rows(result)
    failed = result.failed
    labels = {k: f"{k} ({u})" for k, u in parameter_units(sweep).items()}
    lines = [f"# Sweep `{sweep.name}`", "",
             f"`sbw-fusion sweep {sweep.path}` over `{sweep.scenario.path}`: {len(result.runs)} runs "
             f"({len(result.runs) - len(failed)} complete, {len(failed)} failed, {result.skipped} taken from an "
             f"earlier run of the same sweep), {result.wall_time_s:.1f} s wall time. Metrics in `metrics.parquet` "
             "(RMSE, max error, amplitude error in N.m, lag in ms); time series in `timeseries/`.", ""]
    if sweep.description:
        lines += [sweep.description, ""]
    swept = [[k, "grid", ", ".join(map(str, v))] for k, v in sweep.grid.items()]
    swept += [[k, f"random ({sweep.draws} draws, seed {sweep.seed})", f"{d} {lo:g}, {hi:g}"]
              for k, (d, lo, hi) in sweep.random.items()]
    swept += [[k, "same as", v] for k, v in sweep.same.items()]
    lines += ["## Swept", "", _table(["parameter", "how", "values"], swept) if swept else "Nothing swept.", ""]
    if failed:
        frows = [[r["run_id"], ", ".join(f"{k}={v}" for k, v in r.get("params", {}).items()),
                  " ".join(str(r.get("error", "")).split()).replace("|", "/")] for r in failed]
        lines += ["## Failed runs", "", _table(["run", "parameters", "error"], frows), ""]
    if rows:
        by_method: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for _, row in rows:
            by_method[row["method"]].append(row)
        mrows = []
        for m in _methods(by_method):
            rs = by_method[m]
            mrows.append([m, len(rs), sum(r["rmse"] for r in rs) / len(rs), max(r["rmse"] for r in rs),
                          max(r["max_error"] for r in rs)])
        lines += ["## Over all complete runs", "",
                  _table(["method", "runs", "mean RMSE (N.m)", "worst RMSE (N.m)", "worst max error (N.m)"], mrows), ""]
        wins = sum(1 for run in result.runs if result.records[run.run_id].get("status") == "ok"
                   and _fusion_best(result.records[run.run_id]["rows"]))
        ok = len(result.runs) - len(failed)
        lines += [f"The fusion has the lowest RMSE of DR, DO and fusion in {wins} of {ok} complete runs.", ""]
        lines += _wins_section(result, labels)
        lines += ["## Plots", ""]
        for key in [k for k in sweep.grid if len(sweep.grid[k]) > 1]:
            name = f"rmse_vs_{_slug(key)}.png"
            if _line_plot(rows, key, out / name, labels[key]):
                lines += [f"![RMSE against {key}]({name})", ""]
        for key in [k for k, (dist, _, _) in sweep.random.items() if dist != "integers"]:
            name = f"rmse_vs_{_slug(key)}.png"
            if _scatter(rows, key, out / name, labels[key]):
                lines += [f"![RMSE against {key} (drawn)]({name})", ""]
        grid_keys = [k for k in sweep.grid if len(sweep.grid[k]) > 1]
        if len(grid_keys) >= 2:
            kx, ky = grid_keys[:2]
            name = f"heatmap_{_slug(kx)}_{_slug(ky)}.png"
            if _heat_map(rows, kx, ky, out / name, labels):
                lines += [f"![fusion RMSE over {kx} and {ky}]({name})", ""]
    text = "\n".join(lines)
    path = out / "report.md"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return path


def parameter_units(sweep) -> dict[str, str]:
    """The unit of each swept parameter, from its FMU's modelDescription ("1" if it declares none)."""
    from ..cosim.master import read_fmu_description, variable_unit
    from ..cosim.ssp import load_system

    units = {"stop_time": "s", "step_size": "s"}
    with load_system(sweep.scenario.system, check_fmus=False) as system:
        fmus = {c.name: c.fmu for c in system.components}
    descriptions: dict[str, Any] = {}
    for key in sweep.swept:
        if key in units:
            continue
        comp, _, var = key.partition(".")
        if comp not in descriptions and comp in fmus:
            descriptions[comp] = read_fmu_description(fmus[comp])[0]
        md = descriptions.get(comp)
        v = next((v for v in md.modelVariables if v.name == var), None) if md is not None else None
        units[key] = (variable_unit(v) if v is not None else None) or "1"
    return {k: units[k] for k in sweep.swept}


def _fusion_best(rows: list[dict[str, Any]]) -> bool:
    e = {r["method"]: r["rmse"] for r in rows}
    return all(k in e for k in ("dr", "do", "fusion")) and e["fusion"] < min(e["dr"], e["do"])


def fusion_wins(result) -> dict[str, Any]:
    """Over the complete runs whose metrics include dr, do and fusion: per metric (``rmse``,
    ``max_error``) the number of runs where the fusion is below DR, below DO, below both (strictly:
    a tie is no win), and per run the margin ``fusion - min(DR, DO)`` (N.m; > 0: the fusion loses).

    Returns ``{"runs": n, "rmse": {"vs_dr", "vs_do", "vs_both"}, "max_error": {...},
    "margins": [(run_id, params, {"rmse": margin, "max_error": margin}), ...]}``."""
    counts = {k: {"vs_dr": 0, "vs_do": 0, "vs_both": 0} for k in ("rmse", "max_error")}
    margins, ratios, both = [], {"rmse": [], "max_error": []}, 0
    for run in result.runs:
        rec = result.records[run.run_id]
        if rec.get("status") != "ok":
            continue
        by = {r["method"]: r for r in rec.get("rows") or []}
        if not all(m in by for m in ("dr", "do", "fusion")):
            continue
        margin = {}
        for k in counts:
            f, dr, do = by["fusion"][k], by["dr"][k], by["do"][k]
            counts[k]["vs_dr"] += f < dr
            counts[k]["vs_do"] += f < do
            counts[k]["vs_both"] += f < min(dr, do)
            margin[k] = f - min(dr, do)
            ratios[k].append(f / min(dr, do) if min(dr, do) > 0.0 else math.inf)
        both += margin["rmse"] < 0.0 and margin["max_error"] < 0.0
        margins.append((run.run_id, run.params, margin))
    return {"runs": len(margins), **counts, "margins": margins, "ratios": ratios, "vs_both_metrics": both}


def ratio_quantiles(values: list[float]) -> dict[str, float]:
    """Median, 90th percentile (linear interpolation between order statistics, numpy's default) and
    largest of ``values`` (the fusion's error over the better input's: below 1 the fusion wins)."""
    import numpy as np

    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.quantile(a, 0.9)), "worst": float(np.max(a))}


def _wins_section(result, labels: dict[str, str]) -> list[str]:
    w = fusion_wins(result)
    n = w["runs"]
    if n == 0:
        return ["The runs' metrics do not include dr, do and fusion: no win shares.", ""]

    def share(k: int) -> str:
        return f"{k} of {n} ({100.0 * k / n:.1f} %)"

    rows = [[label, share(w[k]["vs_dr"]), share(w[k]["vs_do"]), share(w[k]["vs_both"])]
            for k, label in (("rmse", "RMSE"), ("max_error", "maximum error"))]
    quantiles = {k: ratio_quantiles(w["ratios"][k]) for k in ("rmse", "max_error")}
    qrows = [[label, f"{q['median']:.3f}", f"{q['p90']:.3f}", f"{q['worst']:.3f}"]
             for label, q in (("RMSE ratio", quantiles["rmse"]), ("maximum error ratio", quantiles["max_error"]))]
    lines = ["## Where the fusion wins", "",
             f"Complete runs with DR, DO and fusion: {n}. A win is a strictly lower error (N.m) than the other "
             "method's in the same run.", "",
             _table(["metric", "fusion below DR (runs, %)", "fusion below DO (runs, %)",
                     "fusion below both (runs, %)"], rows), "",
             f"Below both in RMSE and in maximum error: {share(w['vs_both_metrics'])}.", "",
             "The fusion's error over the better of DR and DO in the same run (1: a tie; below 1 the fusion is "
             "better):", "",
             _table(["metric", "median", "90th percentile", "worst"], qrows), ""]
    keys = sorted({k for _, params, _ in w["margins"] for k in params})
    for k, label in (("rmse", "RMSE"), ("max_error", "maximum error")):
        worst = sorted(w["margins"], key=lambda item, k=k: -item[2][k])[:WORST]
        wrows = [[run_id, f"{m[k]:+.3f}", *[params.get(p, "-") for p in keys]] for run_id, params, m in worst]
        lines += [f"### The {len(worst)} worst runs by fusion {label} minus the better of DR and DO", "",
                  _table(["run", f"fusion {label} - min(DR, DO) (N.m)", *[labels.get(p, p) for p in keys]], wrows), ""]
    return lines
