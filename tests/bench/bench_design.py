"""Benchmark of the offline design: prints wall times, asserts nothing.

Run with ``make bench``. Times are after imports (cvxpy, scipy already loaded).
"""

from __future__ import annotations

import statistics
import time

import cvxpy  # noqa: F401  (import cost excluded from the figures)
import numpy as np
from racfmu.design import augment, run_design, synthesize_krc
from racfmu.model import load_model


def timeit(fn, repeat: int = 7) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times)


def main() -> None:
    model = load_model()
    run_design(model)  # warm-up (first cvxpy canonicalization)
    med, best = timeit(lambda: run_design(model))
    d = run_design(model)
    print("racfmu design benchmark (median / best of 7, after imports)")
    print(f"  whole design (LQR/P + 4 LMIs + certificates)  {med*1e3:8.1f} ms / {best*1e3:8.1f} ms"
          f"   goal < 500 ms: {'met' if med < 0.5 else 'NOT met'}")
    for k, v in d.timings.items():
        print(f"    {k:<28s} {v*1e3:8.2f} ms")
    aug = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp)
    for solver in ("CLARABEL", "SCS"):
        solves, walls, gammas = [], [], []
        for _ in range(5):
            syn = synthesize_krc(d.Am, aug.B, model.design, solver=solver)
            solves.append(syn.info["solve_time"])
            walls.append(syn.info["wall_time"])
            gammas.append(syn.gamma)
        print(f"  synthesis LMI, {solver:<8s}: solver {statistics.median(solves)*1e3:8.2f} ms, "
              f"with cvxpy {statistics.median(walls)*1e3:8.2f} ms, gamma_wz {np.median(gammas):.6f}"
              f", iterations {syn.info['iterations']}")


if __name__ == "__main__":
    main()
