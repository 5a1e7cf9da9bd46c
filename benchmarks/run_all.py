"""``make bench``: every benchmark of the bench in one run, side by side, into
``benchmarks/results/latest.json`` and ``benchmarks/results/latest.md``.

    .venv/bin/python benchmarks/run_all.py [--quick]

Each benchmark runs in its own process (a process that hosted pythonfmu FMUs leaves through
``os._exit``), one after the other on the same machine, and writes its figures as JSON:

- ``bench_controls.py``, before and after every benchmark: the machine controls, two figures
  the project's code does not change: the C control (``control_loop.c``, a fixed floating-point
  workload compiled here, median ns per block) and the trivial FMU's doStep in the C loop. Every
  timing of the table is also given as multiples of the two (``= a C, b T``), each against the
  mean of the controls measured just before and just after its benchmark, so that a slow day
  (another job on the machine) reads as a slow day and not as a regression;
- ``bench_estimator_fmu.py``: the doStep of the native estimator (``SbwTorqueEstimatorNative.fmu``,
  C), of the trivial FMU (a plain pythonfmu FMU, one input, one output), of the SbwSlave
  pass-through and of ``SbwTorqueEstimator.fmu`` (pythonfmu), all through one harness, in a C
  timing loop and through ctypes (goals: the native at most 1 us and 0.25x the trivial FMU's;
  the pythonfmu estimator at most 4x the SbwSlave pass-through's);
- ``bench_plumbing.py``: the FMI plumbing of the Python FMUs (``VehiclePlant.fmu`` with a step that
  does nothing) against the trivial FMU's whole doStep, C loop (goal: at most 1.5 us above it);
- ``bench_closed_loop.py``: the four-FMU closed loop at 1 ms with the pythonfmu estimator
  (``systems/sbw_hil.ssd``) and with the native one (``systems/sbw_hil_native.ssd``), side by
  side: real-time factor (goal: at least 20) and doStep, get and set cost per FMU through the
  harness, with the trivial FMU and the SbwSlave pass-through alone as the floors;
- ``bench_master.py`` on ``systems/sbw_hil.ssd``: the harness against ``fmpy.simulate_fmu`` (one
  FMU) and against libcosim on the same ``.ssd`` (goal: at least 5x faster);
- ``bench_sweep.py``: sweep throughput on 1 and 2 Dask workers (goal: at least 1.8x);
- ``bench_solver_steps.py``: the accuracy the plant's internal solver steps keep (the shipped
  steps against four times finer ones, and coarser rack steps);
- the paper reproduction: ``sbw-fusion paper`` into a temporary folder, its wall time (goal:
  under 60 s).

``--quick`` shortens every benchmark (for a look, not for figures to quote). A full run also
writes the table, with its date, machine and load line, into ``docs/performance.md`` between
the markers ``<!-- bench:start -->`` and ``<!-- bench:end -->`` (:func:`write_docs`);
``--docs-only`` runs nothing and writes that block from ``benchmarks/results/latest.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PY = sys.executable


def machine() -> dict[str, str]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": str(os.cpu_count()), "python": platform.python_version(),
            "system": f"{platform.system()} {platform.release()}",
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"), "load_at_start": load()}


def load() -> str:
    """The load averages (1, 5, 15 min): others' work on the machine, which the figures share it with."""
    try:
        return ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "?"


def run(name: str, args: list[str], tmp: Path) -> dict:
    out = tmp / f"{name}.json"
    at_start = load()
    t0 = time.perf_counter()
    done = subprocess.run([PY, str(HERE / f"{name}.py"), *args, "--json", str(out)], cwd=ROOT,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    print(f"{name}: {wall:.0f} s, exit {done.returncode}", flush=True)
    if done.returncode != 0 or not out.is_file():
        return {"error": (done.stdout + done.stderr)[-2000:], "wall_s": wall}
    figures = json.loads(out.read_text())
    figures["wall_s"] = wall
    figures["load_at_start"] = at_start
    return figures


def paper(tmp: Path) -> dict:
    t0 = time.perf_counter()
    done = subprocess.run([str(Path(PY).with_name("sbw-fusion")), "paper", "--out", str(tmp / "paper")], cwd=ROOT,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    print(f"paper: {wall:.0f} s, exit {done.returncode}", flush=True)
    return {"wall_s": wall, "exit": done.returncode, "recalibrated": "recalibrating" in done.stdout}


def ns(value: float) -> str:
    """A per-call time given in ns: ns below a microsecond, else us."""
    return f"{value:.0f} ns" if value < 1000 else f"{value / 1000:.2f} us"


def per(controls: dict | None, *ns_values: float) -> str:
    """`` (= a C, b T)``: the timings ``ns_values`` (ns) as multiples of the C control (C) and of
    the trivial FMU's doStep (T) measured around their benchmark; "" without controls."""
    if not controls:
        return ""
    c, t = controls["c_control_ns"], controls["trivial_do_step_ns"]
    return (f" (= {' / '.join(f'{v / c:.3g}' for v in ns_values)} C, "
            f"{' / '.join(f'{v / t:.3g}' for v in ns_values)} T)")


def estimator_rows(est: dict) -> list[str]:
    """The doStep rows of bench_estimator_fmu's figures."""
    figures, modes, names = est["ns_per_call"], est["modes"], est["contenders"]
    order = [k for k in ("native", "plain", "sbwslave", "estimator") if k in names]
    short = {"native": "native (C)", "plain": "trivial (plain pythonfmu)", "sbwslave": "SbwSlave pass-through",
             "estimator": "SbwTorqueEstimator (pythonfmu)"}
    lines = []
    ctl = est.get("controls")
    native = est.get("native", {})
    if "do_step_ns" in native:
        goal_mode = native["goal_mode"]
        met = "met" if native["goal_ns_met"] and native["goal_ratio_met"] else "NOT met"
        lines.append(f"| SbwTorqueEstimatorNative.fmu doStep ({modes[goal_mode]}) vs the trivial FMU (plain pythonfmu, "
                     f"1 in, 1 out) | {ns(native['do_step_ns'])} vs {ns(figures[goal_mode]['plain'])} = "
                     f"{native['ratio']:.3f}x ({met}){per(ctl, native['do_step_ns'])} | <= 1 us and <= 0.25x |")
    else:
        lines.append(f"| SbwTorqueEstimatorNative.fmu doStep | not measured: {native.get('skipped', 'no figures')} "
                     "| <= 1 us and <= 0.25x |")
    lines.append(f"| &nbsp; per call: {' / '.join(short[k] for k in order)} | | |")
    for mode, label in modes.items():
        values = [figures[mode][k] for k in order]
        lines.append(f"| &nbsp; &nbsp; {label} | {' / '.join(map(ns, values))}{per(ctl, *values)} | |")
    each = figures.get("py_do_step_each", {})
    if "estimator" in each and "sbwslave" in each:
        lines.append(f"| SbwTorqueEstimator.fmu doStep vs the SbwSlave pass-through ({modes['py_do_step_each']}) | "
                     f"{ns(each['estimator'])} vs {ns(each['sbwslave'])} = {est['estimator_over_pass_through']:.2f}x"
                     f"{per(ctl, each['estimator'], each['sbwslave'])} | <= 4x |")
        lines.append(f"| &nbsp; the same vs the trivial FMU (plain pythonfmu) | {ns(each['estimator'])} vs "
                     f"{ns(each['plain'])} = {est['estimator_over_plain']:.2f}x | |")
    return lines


def plumbing_rows(plumb: dict) -> list[str]:
    """The rows of bench_plumbing's figures."""
    ctl, c = plumb.get("controls"), plumb["ns_per_call"]["c_do_step"]
    met = "met" if plumb["goal_met"] else "NOT met"
    lines = [f"| Python FMU plumbing (VehiclePlant.fmu, step_model a no-op) above the trivial FMU's whole doStep, "
             f"C loop | {ns(plumb['plumbing_over_plain_ns'])} ({ns(c['plumbing'])} - {ns(c['plain'])}; {met})"
             f"{per(ctl, plumb['plumbing_over_plain_ns'])} | <= 1.5 us |"]
    pieces = plumb.get("breakdown_ns", {})
    if pieces:
        lines.append("| &nbsp; of its doStep: " + " / ".join(pieces) + " | "
                     + " / ".join(ns(v) for v in pieces.values()) + f"{per(ctl, *pieces.values())} | |")
    lines.append(f"| &nbsp; VehiclePlant.fmu doStep: whole / its model's own step | {ns(c['plant'])} / "
                 f"{ns(plumb['model_step_ns'])}{per(ctl, c['plant'], plumb['model_step_ns'])} | |")
    return lines


def closed_loop_rows(loop: dict) -> list[str]:
    """The rows of bench_closed_loop's figures, one block per system."""
    lines = []
    ctl = loop.get("controls")
    systems = loop["systems"]
    for label, fig in systems.items():
        estimator = fig["fmus"].get("estimator", "?")
        lines.append(f"| closed loop, 4 FMUs, 1 ms ({label}, estimator {estimator}), "
                     f"whole {loop['simulated_s']:g}-s run | real-time factor {fig['real_time_factor']:.2f} "
                     f"({fig['us_per_step']:.0f} us per step){per(ctl, fig['us_per_step'] * 1e3)} | >= 20 |")
        lines.append(f"| &nbsp; stepping alone (without instantiation and initialisation) | real-time factor "
                     f"{fig['real_time_factor_stepping']:.2f} | |")
        lines.append(f"| &nbsp; the same with the master's Python loop: whole run / stepping | "
                     f"{fig['python_loop_real_time_factor']:.2f} / {fig['python_loop_real_time_factor_stepping']:.2f} "
                     "| |")
        for name, c in fig["per_fmu_us"].items():
            lines.append(f"| &nbsp; {name}: doStep / get / set | {c['doStep']:.1f} / {c['get']:.1f} / {c['set']:.1f} us"
                         f"{per(ctl, c['doStep'] * 1e3, c['get'] * 1e3, c['set'] * 1e3)} | |")
        lines.append(f"| &nbsp; master's Python loop and recording (timed run) | {fig['master_rest_us']:.1f} us"
                     f"{per(ctl, fig['master_rest_us'] * 1e3)} | |")
    for label, why in loop.get("skipped", {}).items():
        lines.append(f"| closed loop ({label}) | skipped: {why.splitlines()[0]} | |")
    ran = list(systems)
    if len(ran) >= 2:
        a = systems[ran[0]]
        for label in ran[1:]:
            b = systems[label]
            lines.append(f"| closed loop, {label} against {ran[0]}: real-time factor, whole run / stepping | "
                         f"{b['real_time_factor'] / a['real_time_factor']:.2f}x / "
                         f"{b['real_time_factor_stepping'] / a['real_time_factor_stepping']:.2f}x | |")
    for key, us in loop.get("floor_us_per_step", {}).items():
        lines.append(f"| floor: {loop['floor_labels'][key]} alone in the harness, all in | {us:.1f} us per step"
                     f"{per(ctl, us * 1e3)} | |")
    return lines


def markdown(results: dict) -> str:
    m = results["machine"]
    lines = ["# Benchmarks (`make bench`)", "",
             f"{m['date']}; {m['cpu']}, {m['cores']} cores, {m['system']}, Python {m['python']}. "
             "Medians; every benchmark in its own process, one after the other. "
             f"Load averages (1, 5, 15 min) at the start: {m.get('load_at_start', '?')}.", "",
             "| what | figure | goal |", "|---|---|---|"]
    controls = results.get("controls", {})
    if controls.get("runs"):
        runs = controls["runs"]
        c = [r["c_control_ns"] for r in runs]
        t = [r["trivial_do_step_ns"] for r in runs]
        lines.append(f"| machine controls (the code does not change them), {len(runs)} runs around the benchmarks: "
                     f"C = the C control (control_loop.c, a block of {runs[0]['c_control']['block_iterations']} "
                     "recurrence steps), T = the trivial FMU's doStep (C loop); every timing below also as "
                     "multiples of them (= a C, b T) | "
                     f"C {statistics.median(c):.0f} ns ({min(c):.0f} .. {max(c):.0f}), "
                     f"T {statistics.median(t):.0f} ns ({min(t):.0f} .. {max(t):.0f}) | (machine) |")
    est = results.get("estimator_fmu", {})
    if "ns_per_call" in est:
        lines += estimator_rows(est)
    plumb = results.get("plumbing", {})
    if "ns_per_call" in plumb:
        lines += plumbing_rows(plumb)
    loop = results.get("closed_loop", {})
    if "systems" in loop:
        lines += closed_loop_rows(loop)
    mas = results.get("master", {})
    if "us_per_fmu_step" in mas:
        ctl = mas.get("controls")
        f = mas["us_per_fmu_step"]
        ours, fm = f.get("ours (sim_harness.cosim.master.simulate)"), f.get("fmpy.simulate_fmu")
        if ours and fm:
            lines.append(f"| VehiclePlant.fmu alone: ours vs fmpy.simulate_fmu, per step | {ours:.1f} vs {fm:.1f} us = "
                         f"{ours / fm:.2f}x{per(ctl, ours * 1e3, fm * 1e3)} | <= 1.2x |")
        gs = f.get("ours, Gauss-Seidel (simulate_system)")
        lib = next((v for k, v in f.items() if k.startswith("libcosim") and "calling thread" not in k), None)
        lib0 = next((v for k, v in f.items() if "calling thread" in k), None)
        if gs and lib:
            lines.append(f"| {mas['ssd']} ({mas['fmus_in_ssd']} FMUs): ours (GS) vs libcosim, per FMU step | "
                         f"{gs:.1f} vs {lib:.1f} us: ours {lib / gs:.2f}x faster{per(ctl, gs * 1e3, lib * 1e3)} "
                         "| >= 5x faster |")
        if gs and lib0:
            lines.append(f"| &nbsp; vs libcosim stepping on the calling thread | {gs:.1f} vs {lib0:.1f} us: "
                         f"{lib0 / gs:.2f}x | (reference) |")
    sw = results.get("sweep", {})
    if "runs_per_s" in sw:
        r = sw["runs_per_s"]
        lines.append(f"| sweep throughput, 1 vs 2 Dask workers ({sw['runs']} runs) | {r['1']['compute']:.3f} vs "
                     f"{r['2']['compute']:.3f} runs/s = {sw['ratio_2_over_1']['compute']:.2f}x "
                     f"(steady {sw['ratio_2_over_1']['steady']:.2f}x) | >= 1.8x |")
    steps = results.get("solver_steps", {})
    if "scenarios" in steps:
        labels = ", ".join(steps["signals"])
        for name, by_variant in steps["scenarios"].items():
            ref = by_variant["4x finer (reference)"]["fusion_rmse_Nm"]
            for variant in ("shipped", "rack 1 ms"):
                entry = by_variant[variant]
                dev = " / ".join(f"{v:.2g}" for v in entry["max_deviation_percent_of_peak"].values())
                lines.append(f"| internal steps, {name}, {variant} vs 4x finer: max deviation ({labels}), "
                             f"% of peak; fusion RMSE | {dev} %; {entry['fusion_rmse_Nm']:.4f} vs {ref:.4f} N.m | |")
    pap = results.get("paper", {})
    if "wall_s" in pap:
        note = " (it recalibrated)" if pap.get("recalibrated") else ""
        lines.append(f"| paper reproduction (`sbw-fusion paper`) | {pap['wall_s']:.1f} s{note}"
                     f"{per(pap.get('controls'), pap['wall_s'] * 1e9)} | < 60 s |")
    errors = [k for k, v in results.items() if isinstance(v, dict) and "error" in v]
    if errors:
        lines += ["", "Failed: " + ", ".join(errors) + " (see latest.json)."]
    return "\n".join(lines) + "\n"


DOCS = ROOT / "docs" / "performance.md"
DOCS_START, DOCS_END = "<!-- bench:start -->", "<!-- bench:end -->"


def docs_block(results: dict) -> str:
    """The table of :func:`markdown` with its date, machine and load line, without its title."""
    text = markdown(results)
    title = "# Benchmarks (`make bench`)\n\n"
    return text[len(title):] if text.startswith(title) else text


def write_docs(results: dict, path: Path = DOCS) -> None:
    """Replace the block between the bench markers of ``path`` by :func:`docs_block`."""
    text = path.read_text(encoding="utf-8")
    if DOCS_START not in text or DOCS_END not in text:
        raise ValueError(f"{path}: no {DOCS_START} ... {DOCS_END} block")
    head, rest = text.split(DOCS_START, 1)
    _, tail = rest.split(DOCS_END, 1)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(f"{head}{DOCS_START}\n{docs_block(results)}{DOCS_END}{tail}", encoding="utf-8")
    tmp.replace(path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs: a look, not figures to quote")
    parser.add_argument("--docs-only", action="store_true",
                        help=f"run nothing: write {DOCS.relative_to(ROOT)}'s block from results/latest.json")
    args = parser.parse_args()
    if args.docs_only:
        write_docs(json.loads((HERE / "results" / "latest.json").read_text(encoding="utf-8")))
        print(f"wrote {DOCS}")
        return 0
    q = args.quick
    results: dict = {"machine": machine(), "controls": {"runs": []}}
    with tempfile.TemporaryDirectory(prefix="sbw_bench_") as tmp:
        tmp = Path(tmp)
        control_args = ["--work", str(tmp / "controls"), "--blocks", "1001" if q else "4001",
                        "--steps", "2000" if q else "5000"]
        runs = results["controls"]["runs"]

        def controls(after: str) -> dict | None:
            """The machine controls now (after the benchmark ``after``); None if they failed."""
            figures = run("bench_controls", control_args, tmp)
            if "error" in figures:
                results["controls"].setdefault("errors", []).append({"after": after, "error": figures["error"]})
                return None
            figures["after"] = after
            runs.append(figures)
            return figures

        def bracketed(name: str, figures: dict, before: dict | None) -> dict | None:
            """Store ``figures`` with the mean of the controls measured just before and just after them;
            return the controls after."""
            after = controls(name)
            around = [c for c in (before, after) if c]
            if around and "error" not in figures:
                figures["controls"] = {key: statistics.fmean(c[key] for c in around)
                                       for key in ("c_control_ns", "trivial_do_step_ns")}
            results[name] = figures
            return after

        last = controls("start")
        last = bracketed("estimator_fmu", run("bench_estimator_fmu", ["--steps", "2000" if q else "20000",
                                                                        "--repeats", "3" if q else "15"], tmp), last)
        last = bracketed("plumbing", run("bench_plumbing", ["--steps", "1000" if q else "3000",
                                                            "--repeats", "3" if q else "9"], tmp), last)
        last = bracketed("closed_loop", run("bench_closed_loop", ["--seconds", "1" if q else "5",
                                                                  "--repeats", "3" if q else "9"], tmp), last)
        last = bracketed("master", run("bench_master", ["--ssd", str(ROOT / "systems" / "sbw_hil.ssd"),
                                                        "--repeats", "3" if q else "7"], tmp), last)
        last = bracketed("sweep", run("bench_sweep", ["--runs", "6" if q else "24", "--repeats", "1" if q else "3"],
                                      tmp), last)
        results["solver_steps"] = run("bench_solver_steps", [], tmp)  # accuracy: no controls needed
        bracketed("paper", paper(tmp), controls("solver_steps"))
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "latest.json").write_text(json.dumps(results, indent=1), encoding="utf-8")
    text = markdown(results)
    (out / "latest.md").write_text(text, encoding="utf-8")
    print("\n" + text)
    print(f"wrote {out / 'latest.json'} and {out / 'latest.md'}")
    if not q:  # a quick run's figures are not to be quoted
        write_docs(results)
        print(f"wrote {DOCS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
