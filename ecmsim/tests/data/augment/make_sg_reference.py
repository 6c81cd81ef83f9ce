"""Writes savgol_reference.json: scipy's first-order Savitzky-Golay outputs for ecmsim's tests.

Usage (from the repository root):
    python3 -m venv /tmp/sgvenv && /tmp/sgvenv/bin/pip install numpy scipy
    /tmp/sgvenv/bin/python ecmsim/tests/data/augment/make_sg_reference.py

Every input is built from closed-form expressions and a fixed-seed generator, so rerunning the
script reproduces the file. Each case records the window given to scipy; cases with
"request_window" larger than the signal check ecmsim's documented shrinking rule (scipy itself
refuses windows longer than the signal in mode="interp").
"""

import json
from pathlib import Path

import numpy as np
import scipy
from scipy.signal import savgol_filter

OUT = Path(__file__).with_name("savgol_reference.json")


def signals():
    rng = np.random.default_rng(20240607)
    t9 = np.arange(9, dtype=float)
    t15 = np.arange(15, dtype=float)
    t21 = np.arange(21, dtype=float)
    yield "noisy_sine_21", np.sin(0.35 * t21) + 0.1 * rng.standard_normal(21)
    yield "ramp_with_noise_15", 0.8 * t15 - 3.0 + 0.05 * rng.standard_normal(15)
    yield "step_9", np.where(t9 < 4, 0.0, 1.0)
    yield "quadratic_11", 0.1 * np.arange(11, dtype=float) ** 2
    # A camera position series in mm (one axis of a bowed, tremoring approach).
    s = t15 / 14.0
    min_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    yield "position_x_mm_15", 12.0 + 7.5 * min_jerk + 0.06 * rng.standard_normal(15)
    bow = np.sin(np.pi * np.arange(13) / 12.0)
    yield "position_z_mm_13", 45.0 - 2.0 * bow + 0.06 * rng.standard_normal(13)


def case(name, x, window, request_window):
    y = savgol_filter(x, window, 1, mode="interp")
    return {
        "name": name,
        "window": window,
        "request_window": request_window,
        "x": x.tolist(),
        "y": y.tolist(),
    }


def main():
    cases = []
    for name, x in signals():
        for window in (3, 5, 7):
            cases.append(case(name, x, window, window))
    # Shrinking: a 6-sample signal with a requested window of 9 uses 5; 7 samples with 11 use 7.
    for n, request, used in ((6, 9, 5), (7, 11, 7)):
        x = np.cos(0.9 * np.arange(n, dtype=float)) + 0.2 * np.arange(n)
        cases.append(case(f"shrunk_{n}", x, used, request))
    doc = {
        "generator": "ecmsim/tests/data/augment/make_sg_reference.py",
        "scipy": scipy.__version__,
        "numpy": np.__version__,
        "call": "scipy.signal.savgol_filter(x, window, 1, mode='interp')",
        "cases": cases,
    }
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {len(cases)} cases to {OUT}")


if __name__ == "__main__":
    main()
