"""Cold compile: the time to compile the kernels from nothing, of this tree and of another commit.

Run (docs/performance.md, "Cold compile without wrappers")::

    python benchmarks/cold_compile.py                          # this tree, one run
    python benchmarks/cold_compile.py --against f8c665a        # this tree and f8c665a side by side
    python benchmarks/cold_compile.py --against f8c665a --rounds 3 --top 12

Each run is one short smoke realization (``ensemble simulate configs/smoke.toml --seed 0 --set
compaction.displacement_mm=0.2``: three steps, every kernel of a displacement-controlled scene
compiled) in a fresh process with an empty ``NUMBA_CACHE_DIR``, timed from the import of the
package to the end. With ``--against REV`` the commit is checked out in a temporary git worktree
and the two trees run **at the same time, one on each core**: the host's speed drifts by up to
1.5 x within minutes, so runs one after the other do not compare, and two runs side by side see the
same host (docs/performance.md, twelfth session). The ratio of the two is what to read. ``--top``
prints the functions that took longest to compile (Numba's compile events, exclusive of the
kernels they call).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the child: time one short smoke realization with Numba's compile events listened to
CHILD = r"""
import collections, json, sys, time
t0 = time.perf_counter()
sys.path.insert(0, sys.argv[1])
from numba.core import event
own = collections.defaultdict(float)
stack = []
class Listener(event.Listener):
    def on_start(self, ev):
        d = ev.data.get("dispatcher")
        stack.append([d.py_func.__qualname__ if d is not None else "?", time.perf_counter(), 0.0])
    def on_end(self, ev):
        name, start, child = stack.pop()
        dt = time.perf_counter() - start
        own[name] += dt - child
        if stack:
            stack[-1][2] += dt
event.register("numba:compile", Listener())
from ensemble.cli import main
try:
    main(["simulate", "configs/smoke.toml", "--seed", "0", "--set", "compaction.displacement_mm=0.2",
          "--out", sys.argv[2], "--no-progress"], standalone_mode=False)
except SystemExit as e:
    if e.code:
        raise
print(json.dumps({"wall_s": time.perf_counter() - t0, "compile_s": sum(own.values()), "own": own}))
"""


def start(tree: Path, scratch: Path) -> subprocess.Popen:
    """One cold run of ``tree`` in the background (its own empty Numba cache and output)."""
    cache = Path(tempfile.mkdtemp(dir=scratch, prefix="cache-"))
    out = Path(tempfile.mkdtemp(dir=scratch, prefix="out-"))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(tree))
    return subprocess.Popen([sys.executable, "-c", CHILD, str(tree), str(out)], cwd=tree, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


def finish(proc: subprocess.Popen, label: str) -> dict:
    out, err = proc.communicate()
    if proc.returncode != 0:
        sys.exit(f"cold_compile: the run of {label} failed (exit {proc.returncode}):\n{err[-2000:]}")
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", metavar="REV", help="also compile this commit, side by side")
    ap.add_argument("--rounds", type=int, default=1, help="runs of each tree (default 1)")
    ap.add_argument("--top", type=int, default=0, help="print the N slowest functions to compile")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds must be at least 1, got {args.rounds}")

    with tempfile.TemporaryDirectory(prefix="cold-compile-") as tmp:
        scratch = Path(tmp)
        trees = {"this tree": ROOT}
        if args.against:
            other = scratch / "other"
            r = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(other), args.against],
                               capture_output=True, text=True)  # fmt: skip
            if r.returncode != 0:
                print(f"cold_compile: cannot check out --against {args.against!r}: {r.stderr.strip()}",
                      file=sys.stderr)  # fmt: skip
                return 2
            trees = {args.against: other, "this tree": ROOT}
        runs = {label: [] for label in trees}
        try:
            for k in range(args.rounds):
                procs = {label: start(tree, scratch) for label, tree in trees.items()}
                for label, proc in procs.items():
                    runs[label].append(finish(proc, label))
                print(f"round {k + 1}: " + ", ".join(f"{label} {runs[label][-1]['wall_s']:.1f} s"
                                                      for label in trees), flush=True)  # fmt: skip
        finally:
            if args.against:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(scratch / "other")],
                               capture_output=True)  # fmt: skip

    med = {label: statistics.median(r["wall_s"] for r in rs) for label, rs in runs.items()}
    for label, rs in runs.items():
        walls = ", ".join(f"{r['wall_s']:.1f}" for r in rs)
        comp = statistics.median(r["compile_s"] for r in rs)
        print(f"{label:>12}: median {med[label]:.1f} s ({walls}); of it compiling {comp:.1f} s")
    if args.against:
        ratios = [b["wall_s"] / a["wall_s"] for a, b in zip(runs[args.against], runs["this tree"], strict=True)]
        print(f"this tree / {args.against}: " + ", ".join(f"{q:.3f}" for q in ratios)
              + f" (median {statistics.median(ratios):.3f}, paired by round)")  # fmt: skip
    if args.top:
        for label, rs in runs.items():
            own = {}
            for r in rs:
                for name, t in r["own"].items():
                    own.setdefault(name, []).append(t)
            rows = sorted(((statistics.median(v), k) for k, v in own.items()), reverse=True)[: args.top]
            print(f"{label}: slowest to compile (median s, exclusive of callees)")
            for t, name in rows:
                print(f"  {t:7.2f}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
