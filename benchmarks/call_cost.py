"""The cost of one return to the compiled loop: ``kernels.stepper.run_steps`` called through the
Numba dispatcher against its compiled entry point (docs/performance.md, "The return to Python").

    python benchmarks/call_cost.py [--config configs/paper-section4.toml] [--rounds 5] [--calls 2000]

Compacts the first 0.5 mm of realization 0 at dt 1e-3 s, keeps the arguments of the last call of
``run_steps`` (which then stands at the end of its schedule, so another call returns DONE at once:
the call, the typing of the arguments and the loop's set-up, no step), and times per round the mean
of ``--calls`` calls through the dispatcher and through the entry point that
``ensemble.compaction._call_run_steps`` uses, and the two ways to find that entry point for a new
lattice: the Python typing of all 18 arguments, and the fingerprint of the lattice's records.
"""

from __future__ import annotations

import argparse
import time

import ensemble.compaction as C
import kernels.stepper as S
from ensemble.config import load_config
from ensemble.packing import pack
from ensemble.realization import make_rng
from ensemble.runner import realization_seed


def per_call_us(f, args, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        f(*args)
    return (time.perf_counter() - t0) / calls * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/paper-section4.toml")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=2000)
    args = ap.parse_args()
    cfg = load_config(args.config, {"compaction.dt_s": 1e-3, "compaction.displacement_mm": 0.5})
    packing = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", 0)))
    seen = {}
    real = C._call_run_steps

    def keep(lat, call_args, entries):
        seen["lat"], seen["args"] = lat, call_args
        return real(lat, call_args, entries)

    C._call_run_steps = keep
    try:
        C.compact(cfg, packing)
    finally:
        C._call_run_steps = real
    lat, call_args = seen["lat"], seen["args"]
    if S.run_steps(*call_args) != S.DONE:
        raise SystemExit("the kept call did not return DONE at once: nothing to time")
    sig = tuple(S.run_steps.typeof_pyval(a) for a in call_args)
    entry = S.run_steps.overloads[sig].entry_point
    records = (lat.lattice, lat.predictor, lat.bars, lat.work, lat.sparse)
    few = max(1, args.calls // 10)
    for r in range(args.rounds):
        d = per_call_us(S.run_steps, call_args, args.calls)
        e = per_call_us(entry, call_args, args.calls)
        t = per_call_us(lambda *a: tuple(S.run_steps.typeof_pyval(x) for x in a), call_args, few)
        f = per_call_us(lambda *a: C._fingerprint(a), records, few)
        print(f"round {r}: dispatcher {d:.1f} us, entry point {e:.1f} us a call; finding the entry "
              f"point: typing the arguments {t:.0f} us, fingerprint of the lattice's records {f:.1f} us")


if __name__ == "__main__":
    main()
