"""The shipped random-steer trace is what tools/make_steer_trace.py writes from the arguments its
scenario names, and it has the properties the tool's docstring states."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "evaluation" / "random_steer_60kmh.toml"


def _tool():
    spec = importlib.util.spec_from_file_location("make_steer_trace", REPO / "tools" / "make_steer_trace.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _arguments() -> tuple[Path, dict[str, float]]:
    line = next(ln for ln in SCENARIO.read_text(encoding="utf-8").splitlines() if "make_steer_trace.py" in ln)
    out = REPO / re.search(r"make_steer_trace\.py (\S+)", line).group(1)
    args = dict(re.findall(r"--(\w+) (\S+)", line))
    return out, {k: (int(v) if k == "seed" else float(v)) for k, v in args.items()}


def test_the_shipped_trace_is_the_tools_output(tmp_path) -> None:
    out, args = _arguments()
    assert out.is_file()
    again = tmp_path / "trace.csv"
    _tool().write(again, args["seed"], args["rms"], args["bandwidth"], args["duration"], args["start"])
    assert again.read_bytes() == out.read_bytes()


def test_the_trace_is_band_limited_seeded_and_starts_at_rest() -> None:
    tool = _tool()
    t, angle = tool.steer_trace(seed=5, rms=0.3, bandwidth=1.0, duration=30.0, start=1.0)
    assert np.allclose(np.diff(t), tool.STEP) and t[-1] == 30.0
    assert np.all(angle[t < 1.0] == 0.0)
    active = angle[t >= 2.0]  # after the fade-in
    assert abs(np.sqrt(np.mean(active ** 2)) - 0.3) < 0.03
    # the 4th-order 1 Hz low pass: almost no power above 2 Hz (its -24 dB point, twice over: zero phase)
    spectrum = np.abs(np.fft.rfft(active)) ** 2
    freq = np.fft.rfftfreq(active.size, tool.STEP)
    assert spectrum[freq > 2.0].sum() < 1e-2 * spectrum.sum()
    same = tool.steer_trace(seed=5, rms=0.3, bandwidth=1.0, duration=30.0, start=1.0)[1]
    other = tool.steer_trace(seed=6, rms=0.3, bandwidth=1.0, duration=30.0, start=1.0)[1]
    assert np.array_equal(same, angle) and not np.array_equal(other, angle)
