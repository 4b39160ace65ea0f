"""Numba-jitted pure kernels over flat NumPy arrays: no classes, no I/O, no config objects.

One module per physical concern (README, What it does): ``deposition`` (stage-1 fall and statics),
``contact`` (overlap lens, binder redistribution, contact length), ``laws`` (core, Kelvin-Voigt
binder, virtual bars), ``lattice`` (triangulation checks and bar filtering), ``assembly``
(stiffness and residual), ``solve`` (banded linear algebra), ``verification`` (boundary checks).
"""

import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path


def _use_source_keyed_cache() -> None:
    """Put Numba's on-disk cache in a folder named after the hash of every kernel source.

    Numba keys a cached function by its own file only, so after an edit (or an upgrade) of a
    kernel that another one calls, the caller's stale machine code would be loaded. A folder per
    version of the sources makes every change start from a clean cache. ``NUMBA_CACHE_DIR`` still
    chooses where the folders live (default: ``~/.cache/granular-lattice``).
    """
    import numba

    here = _Path(__file__).parent
    digest = _hashlib.sha256()
    for path in sorted(here.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    base = _os.environ.get("NUMBA_CACHE_DIR") or _os.path.join(
        _os.environ.get("XDG_CACHE_HOME") or _os.path.expanduser("~/.cache"), "granular-lattice"
    )
    target = _Path(base) / f"kernels-{digest.hexdigest()[:16]}"
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # unwritable: Numba's default (__pycache__ beside the sources) stays
    numba.config.CACHE_DIR = str(target)


_use_source_keyed_cache()
