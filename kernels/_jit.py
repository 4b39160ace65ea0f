"""The two ways a kernel is compiled, and the way Python reaches one that compiled code alone calls.

Numba compiles two wrappers around every function it compiles for a dispatcher, whether or not
anything will use them: a CPython wrapper (unboxes the Python arguments: for the loop's records,
every array of every record) and a C-callable one (for first-class function values). Both go
through LLVM's passes and code generation, and most of the kernels are only ever called by other
kernels, which call the compiled function itself. Leaving them out is what pytensor does for its
Numba backend (pymc-devs/pytensor#765) and what Numba's own ``no_cpython_wrapper`` and
``no_cfunc_wrapper`` options are for (numba/numba#2078); docs/performance.md, "Cold compile
without wrappers", measures what it saves.

- :func:`kernel`: a kernel that Python calls (and compiled code may): ``njit`` with the on-disk
  cache, without the C-callable wrapper, which nothing here uses.
- :func:`compiled_only`: a private kernel (its name starts with ``_``) that only compiled code
  calls, without either wrapper. **Calling one from Python crashes the interpreter**
  (numba/numba#2541), so Python (tests, benchmarks) reaches it through :func:`python_entry`, and
  tests/test_jit.py fails on any Python code that names one otherwise, and on a public kernel
  compiled this way (the public names are the API a user may call from Python).
"""

import functools

from numba import config, njit

_NO_CFUNC = {"no_cfunc_wrapper": True}
_NO_WRAPPERS = {"no_cfunc_wrapper": True, "no_cpython_wrapper": True}


def kernel(fn=None, **options):
    """``njit(cache=True, **options)`` without the C-callable wrapper; ``@kernel`` or ``@kernel(...)``."""
    if fn is None:
        return functools.partial(kernel, **options)
    return njit(cache=True, **_NO_CFUNC, **options)(fn)


def compiled_only(fn=None, **options):
    """:func:`kernel` without the CPython wrapper either: callable from compiled code only."""
    if fn is None:
        return functools.partial(compiled_only, **options)
    return njit(cache=True, **_NO_WRAPPERS, **options)(fn)


@functools.cache
def python_entry(dispatcher):
    """A Python-callable twin of a :func:`compiled_only` kernel (for tests and benchmarks).

    The same source compiled again with the CPython wrapper and without the on-disk cache: Numba's
    cache index is keyed by the signature and the source, not by these options, so a cached twin
    could load the wrapper-less machine code. With ``NUMBA_DISABLE_JIT=1`` the kernel is a plain
    Python function already and is returned as it is.
    """
    py_func = getattr(dispatcher, "py_func", None)
    if py_func is None or config.DISABLE_JIT:
        return dispatcher
    # targetoptions hold the compile options (fastmath, ...), not ``cache``: njit here caches nothing
    options = {k: v for k, v in dispatcher.targetoptions.items() if k not in _NO_WRAPPERS}
    return njit(**options)(py_func)
