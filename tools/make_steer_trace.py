"""Write a random handwheel trace for the ``csv`` manoeuvre: band-limited, seeded, reproducible.

    .venv/bin/python tools/make_steer_trace.py OUT.csv [--seed N] [--rms RAD] [--bandwidth HZ]
        [--duration S] [--start S]

Gaussian white noise (``numpy.random.default_rng(seed)``) through a 4th-order Butterworth low
pass of ``bandwidth`` Hz, run forwards and backwards (zero phase), scaled to an RMS handwheel angle of
``rms`` rad, faded in over its first second by a raised cosine, and zero before ``start``: a driver
steering at random on an open road, with the spectrum of real driving (most of it below 1 Hz,
some up to 2 Hz). Rows every 10 ms, columns ``time`` (s) and ``handwheel_angle`` (rad), as
``vehicle_models.driver.read_steering_csv`` reads them. The scenario that uses a trace names the
command that wrote it; ``tests/test_steer_trace.py`` regenerates the shipped traces and compares.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

STEP = 0.01  # s between rows


def steer_trace(seed: int, rms: float, bandwidth: float, duration: float,
                start: float) -> tuple[np.ndarray, np.ndarray]:
    """(time s, handwheel angle rad) of the trace described in the module docstring."""
    from scipy.signal import butter, sosfiltfilt

    n = int(round(duration / STEP)) + 1
    t = np.arange(n) * STEP
    active = t >= start
    m = int(np.count_nonzero(active))
    white = np.random.default_rng(seed).standard_normal(m)
    sos = butter(4, bandwidth, btype="low", fs=1.0 / STEP, output="sos")
    steer = sosfiltfilt(sos, white)
    steer *= rms / math.sqrt(float(np.mean(steer * steer)))
    fade = np.clip((t[active] - start) / 1.0, 0.0, 1.0)
    steer *= 0.5 - 0.5 * np.cos(math.pi * fade)
    out = np.zeros(n)
    out[active] = steer
    return t, out


def write(path: Path, seed: int, rms: float, bandwidth: float, duration: float, start: float) -> None:
    t, angle = steer_trace(seed, rms, bandwidth, duration, start)
    lines = ["time,handwheel_angle"]
    lines += [f"{a:.2f},{b:.9g}" for a, b in zip(t, angle, strict=True)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rms", type=float, default=0.3, help="RMS handwheel angle, rad")
    ap.add_argument("--bandwidth", type=float, default=1.0, help="low-pass corner, Hz")
    ap.add_argument("--duration", type=float, default=20.0, help="s")
    ap.add_argument("--start", type=float, default=1.0, help="s of zero steer before the trace")
    a = ap.parse_args(argv)
    write(a.out, a.seed, a.rms, a.bandwidth, a.duration, a.start)
    return 0


if __name__ == "__main__":
    sys.exit(main())
