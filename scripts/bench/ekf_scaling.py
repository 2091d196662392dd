"""How the EKF-SLAM costs grow with the map: update O(n²), predict and augment O(n).

Builds a filter with N landmarks (a dense, correlated covariance, by augmenting from a
moving pose), then times one 2-D line update, one 2-D point update, one predict and one
augment at N = 100, 200, 500, 1000, 2000 and prints the ratio to the previous size.
For an O(n²) update the ratio per doubling is ~4 (6.25 for 200 -> 500); for O(n) ~2.

Usage::

    PYTHONPATH=. python scripts/bench/ekf_scaling.py [--sizes 100 200 500] [--repeat 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pcslam.ekf import EkfFilter, LineModel, PointModel, motion_noise


def build(n_landmarks: int, seed: int = 0) -> EkfFilter:
    """A filter with ``n_landmarks`` (half lines, half points) and a dense covariance."""
    rng = np.random.default_rng(seed)
    f = EkfFilter([0.0, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-5]))
    point, line = PointModel((0.25, 0.0, 0.0)), LineModel((0.25, 0.0, 0.0))
    for k in range(n_landmarks):
        u = np.array([0.1, 0.0, 0.02])
        f.predict(u, motion_noise(u, 0.02, 0.02, 0.002, 1e-4))
        if k % 2:
            f.augment([rng.uniform(1, 8), rng.uniform(-2, 2)], np.diag([1e-4, 4e-6]), point)
        else:
            f.augment([rng.uniform(1, 8), rng.uniform(-3, 3)], np.diag([1e-4, 1e-5]), line)
    return f


def best_time(fn, repeat: int) -> float:
    """Median wall time of ``fn()`` over ``repeat`` calls, s."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure(n: int, repeat: int) -> dict[str, float]:
    f = build(n)
    point, line = PointModel((0.25, 0.0, 0.0)), LineModel((0.25, 0.0, 0.0))
    ids = f.landmark_ids
    line_id, point_id = ids[-2], ids[-1]
    R_line, R_point = np.diag([1e-4, 1e-5]), np.diag([1e-4, 4e-6])
    z_line = line.h(f.pose, f.landmark(line_id)[0]) + [0.005, 0.001]
    z_point = point.h(f.pose, f.landmark(point_id)[0]) + [0.005, 0.001]
    u = np.array([0.1, 0.0, 0.02])
    Q = motion_noise(u, 0.02, 0.02, 0.002, 1e-4)
    out = {
        "line update": best_time(lambda: f.update(line_id, z_line, R_line, line), repeat),
        "point update": best_time(lambda: f.update(point_id, z_point, R_point, point), repeat),
        "predict": best_time(lambda: f.predict(u, Q), repeat * 5),
    }
    # Augment into a copy of the arrays so the timed filter keeps its size; the capacity
    # is made ample first so a doubling (a rare, amortised O(n²) copy) is not timed.
    f.reserve(f.size + 2 * repeat + 2)
    out["augment"] = best_time(lambda: f.augment([3.0, 0.5], R_point, point), repeat)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 500, 1000, 2000])
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()
    keys = ["line update", "point update", "predict", "augment"]
    print(f"{'landmarks':>9} {'state':>6} " + " ".join(f"{k:>22}" for k in keys))
    prev = None
    for n in args.sizes:
        res = measure(n, args.repeat)
        cells = []
        for k in keys:
            ratio = f"(x{res[k] / prev[k]:.1f})" if prev else ""
            cells.append(f"{res[k] * 1e3:>12.3f} ms {ratio:>7}")
        print(f"{n:>9} {3 + 2 * n:>6} " + " ".join(cells))
        prev = res


if __name__ == "__main__":
    main()
