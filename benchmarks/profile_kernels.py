"""Where stage 2's time goes, kernel by kernel: Linux ``perf`` sampling with the Numba kernels named.

    python benchmarks/profile_kernels.py                                   # paper-section4, 2 mm at dt 1e-4
    python benchmarks/profile_kernels.py --set scene.width_mm=240 --set scene.height_mm=240 \\
        --set compaction.dt_s=1e-3 --set compaction.displacement_mm=0.5 --seed 3   # the scale issue's box

``perf`` samples the process (``perf record``, 1 kHz of CPU time), but it cannot name the machine
code that Numba compiles at run time. The script writes the map that perf reads for such code
(``/tmp/perf-<pid>.map``: address, size and name of every function of the kernels' compiled
modules, ``kernels.*`` and ``ensemble.*``) and reports only the samples taken while the compaction
ran (stage 1 and the compilation are outside that window), grouped by function: its share of the
samples and its CPU milliseconds a step. A function that LLVM inlined into its caller counts as
the caller.

The map needs the compiled modules, which a kernel loaded from Numba's cache does not keep, so the
script compiles afresh in a temporary ``NUMBA_CACHE_DIR`` (a few minutes; your cache is not
touched). Samples are CPU time, not wall time: a process that shares its core is sampled less
often, not credited with the waiting. Requires ``perf`` on the PATH (``linux-tools``).
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FREQ_HZ = 1000


def write_perf_map() -> int:
    """``/tmp/perf-<pid>.map`` for the Numba functions compiled in this process; their number."""
    from numba.core.registry import CPUDispatcher

    rows = set()
    for mod in list(sys.modules.values()):
        if not getattr(mod, "__name__", "").startswith(("kernels", "ensemble")):
            continue
        for obj in list(vars(mod).values()):
            if not isinstance(obj, CPUDispatcher):
                continue
            for cres in obj.overloads.values():
                lib = cres.library
                module = getattr(lib, "_final_module", None)
                if module is None:
                    continue
                for fn in module.functions:
                    if fn.is_declaration:
                        continue
                    addr = lib.get_pointer_to_function(fn.name)
                    if addr:
                        rows.add((addr, fn.name))
    ordered = sorted(rows)
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as fh:
        for k, (addr, name) in enumerate(ordered):
            end = ordered[k + 1][0] if k + 1 < len(ordered) else addr + 4096
            fh.write(f"{addr:x} {max(16, min(end - addr, 1 << 20)):x} {name}\n")
    return len(ordered)


def child(args) -> None:
    """Compile on a small copy of the scene, pack, write the map, and compact with the window printed."""
    from ensemble.compaction import compact
    from ensemble.config import apply_overrides, load_config, parse_override
    from ensemble.packing import pack
    from ensemble.realization import make_rng
    from ensemble.runner import realization_seed

    cfg = load_config(args.config, dict(parse_override(o) for o in args.overrides))
    cfg = apply_overrides(cfg, {"output.snapshots_at": [], "output.snapshot_every": 0.0})
    seed = realization_seed(cfg.ensemble.seed, "", args.seed)
    # every specialisation the run may take, on a small box: the band path and the sparse one, over
    # 1 mm of travel (rebuilds by flips and by Qhull); what this misses compiles inside the window
    # and is reported
    for smd in ({}, {"compaction.sparse_min_dof": 0}):
        warm = apply_overrides(cfg, {"scene.width_mm": min(30.0, cfg.scene.width_mm),
                                     "scene.height_mm": min(30.0, cfg.scene.height_mm),
                                     "compaction.displacement_mm": max(1.0, 10 * cfg.compaction.dt_s
                                                                       * cfg.compaction.velocity_mm_s),
                                     **smd})  # fmt: skip
        compact(warm, pack(warm, make_rng(seed)))
    packing = pack(cfg, make_rng(seed))
    write_perf_map()
    from numba.core import event

    compiled = []  # kernels compiled inside the window: their compilation is in its samples

    class _Listener(event.Listener):
        def on_start(self, ev):
            compiled.append(ev.data["dispatcher"].py_func.__qualname__ if "dispatcher" in ev.data else "?")

        def on_end(self, ev):
            pass

    listener = _Listener()
    event.register("numba:compile", listener)
    print(f"WINDOW-START {time.monotonic()!r}", flush=True)
    res = compact(cfg, packing)
    print(f"WINDOW-END {time.monotonic()!r}", flush=True)
    event.unregister("numba:compile", listener)
    print(f"COMPILED {','.join(compiled) or '-'}", flush=True)
    write_perf_map()  # kernels compiled during the run (a specialisation the warm-up missed)
    s = res.summary
    print(f"STEPS {s['steps']} {len(packing)} {s['compaction_wall_s']!r}", flush=True)


def _short(symbol: str) -> str:
    """``kernels.sparse.ldl_solve`` from Numba's mangled ``_ZN7kernels6sparse9ldl_solveB3v12B...``."""
    m = re.match(r"_ZN(?:\d+cpython)?((?:\d+[A-Za-z_][A-Za-z_0-9]*)+)", symbol)
    if not m:
        return symbol
    parts, rest = [], m.group(1)
    while rest and rest[0].isdigit():
        k = re.match(r"\d+", rest).group(0)
        name = rest[len(k): len(k) + int(k)]
        parts.append(name)
        rest = rest[len(k) + int(k):]
    return ".".join(p for p in parts if p)


def report(data: Path, start: float, end: float) -> collections.Counter:
    out = subprocess.run(["perf", "report", "-i", str(data), "--no-children", "--sort", "symbol",
                          "--time", f"{start},{end}", "-F", "sample,symbol", "--stdio"],
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    samples = collections.Counter()
    for line in out.splitlines():
        parts = line.split(None, 2)
        if len(parts) == 3 and parts[0].isdigit():
            # perf pads the symbol and may append its IPC columns ("-      -")
            name = re.sub(r"(\s+-)+\s*$", "", parts[2].replace("[.] ", "").strip())
            samples[_short(name)] += int(parts[0])
    return samples


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper-section4.toml"))
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--seed", type=int, default=0, help="the ensemble's realization number")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not any(o.startswith("compaction.displacement_mm=") for o in args.overrides) and not args.child:
        args.overrides = ["compaction.dt_s=1e-4", "compaction.displacement_mm=2.0", *args.overrides]
    if args.child:
        child(args)
        return
    if shutil.which("perf") is None:
        ap.error("perf is not on the PATH (Linux perf, e.g. the linux-tools package)")
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "perf.data"
        env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "numba")}
        cmd = [sys.executable, __file__, "--child", "--config", args.config, "--seed", str(args.seed)]
        for o in args.overrides:
            cmd += ["--set", o]
        print("compiling afresh and running (minutes) ...", file=sys.stderr, flush=True)
        proc = subprocess.run(["perf", "record", "-q", "-k", "CLOCK_MONOTONIC", "-F", str(FREQ_HZ), "-o", str(data),
                               *cmd], env=env, capture_output=True, text=True, cwd=ROOT)  # fmt: skip
        if proc.returncode != 0:
            sys.exit(f"the profiled run failed:\n{proc.stderr.strip()[-2000:]}")
        marks = dict(line.split(" ", 1) for line in proc.stdout.splitlines()
                     if line.startswith(("WINDOW", "STEPS", "COMPILED")))  # fmt: skip
        start, end = float(marks["WINDOW-START"]), float(marks["WINDOW-END"])
        steps, particles, wall = marks["STEPS"].split()
        samples = report(data, start, end)
    total = sum(samples.values())
    steps = int(steps)
    print(f"{particles} particles, {steps} steps, {float(wall) / steps * 1e6:.0f} us a step (wall); "
          f"{total} samples = {total / FREQ_HZ:.2f} s of CPU in the compaction")  # fmt: skip
    if marks["COMPILED"] != "-":
        print(f"(compiled inside the window, so in its samples: {marks['COMPILED']})")
    print("| function | share | CPU ms a step |\n|---|---|---|")
    for name, n in samples.most_common(args.top):
        print(f"| {name} | {100 * n / total:.1f} % | {n / FREQ_HZ / steps * 1e3:.3f} |")


if __name__ == "__main__":
    main()
