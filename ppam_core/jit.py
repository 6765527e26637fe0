"""One compile policy for every kernel: cached to disk (warm start), numpy error model (no
per-division zero checks in the 50 us plant loop), and two of LLVM's fast-math licences:

- `contract`: a*b + c as one fused multiply-add, rounded once instead of twice;
- `arcp`: x / c as x * (1/c), so a division by a parameter becomes a multiplication by a
  reciprocal computed once.

The right-hand side was bound by the divider (about 23 divisions per evaluation), and these two
cut a 6 s simulation by about a third. Each changes a result by an ulp at most, far below RK4's
truncation error at 50 us. The licences that could change what the code means stay off: no
`nnan`/`ninf` (NaN and infinity tests kept), no `reassoc` (sums keep their order), no `afn`.
One kernel gives the same bits on every run; two kernels that inline the same function may
fuse it differently, so results of different kernels are compared with a tolerance, never bits.

numba checks a cached kernel against its own source file only, but a kernel carries the code
of the kernels it calls from other files: after an edit of plant.py, simulate.py's cached
`simulate_kernel` still ran the old plant (seen: the same records after scaling the gravity
term by 1.01). So our kernels' caches are stamped with a hash of the whole package as well:
any edit of ppam_core recompiles them (`make setup` and the test suite's start do it once)."""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.util
import sys
from functools import partial
from pathlib import Path

from numba import njit
from numba.core import caching

PACKAGE = Path(__file__).resolve().parent


def package_digest() -> str:
    """sha256 over every module of ppam_core (kernels also freeze the module constants they read)."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE.rglob("*.py")):
        digest.update(path.relative_to(PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


PACKAGE_DIGEST = package_digest()


class _PackageStamped:
    """A numba cache locator restricted to ppam_core's files, whose stamp adds PACKAGE_DIGEST."""

    @classmethod
    def from_function(cls, py_func, py_file):  # noqa: ANN001, ANN206 - numba's signature
        if not Path(py_file).resolve().is_relative_to(PACKAGE):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[misc]

    def get_source_stamp(self):  # noqa: ANN201 - numba's signature
        return super().get_source_stamp(), PACKAGE_DIGEST  # type: ignore[misc]


# numba's own choice of place ($NUMBA_CACHE_DIR, else beside the source, else the user's cache),
# each with the package stamp, tried before numba's locators
caching.CacheImpl._locator_classes[:0] = [
    type(f"PackageStamped{base.__name__}", (_PackageStamped, base), {})
    for base in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator, caching.UserWideCacheLocator)
]


def _scipy_linalg_installed() -> None:
    if importlib.util.find_spec("scipy.linalg") is None:  # imports only scipy's (lazy) top level
        raise ImportError("scipy.linalg is not installed")


class _CheapBlasProbe(importlib.abc.MetaPathFinder):
    """numba's first dispatch (also of a cached kernel) imports numba.np.arraymath, whose
    module-level probe (`_check_blas`) imports all of scipy.linalg to learn whether np.dot can
    compile: 0.2 s of every process that runs a kernel (the sweep, each rig process, each CLI
    simulation), for BLAS that no kernel of ours calls. While arraymath executes, the probe only
    asks whether scipy.linalg is installed; numba's own check runs again wherever a kernel really
    compiles a BLAS call (numba.np.linalg calls its ensure_blas then)."""

    def find_spec(self, name, path, target=None):  # noqa: ANN001, ANN201 - importlib's signature
        if name != "numba.np.arraymath":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        execute = spec.loader.exec_module

        def exec_module(module) -> None:  # noqa: ANN001
            from numba.np import linalg

            full_check = linalg.ensure_blas
            linalg.ensure_blas = _scipy_linalg_installed
            try:
                execute(module)
            finally:
                linalg.ensure_blas = full_check

        spec.loader.exec_module = exec_module  # type: ignore[method-assign]
        return spec


if "numba.np.arraymath" not in sys.modules:
    sys.meta_path.insert(0, _CheapBlasProbe())

kernel = partial(njit, cache=True, error_model="numpy", fastmath={"contract", "arcp"})
# A kernel that runs a whole simulation or replay (seconds for a long run) lets go of the GIL, so
# the other threads of its process keep running meanwhile: in the web process, the event loop and
# the beats the rig's deadman watches (a comparison with the simulation of a 600 s run held it
# 3.6 s, past the deadman's 0.25 s). The rig's per-tick kernels keep the GIL: a tick must not hand
# it to another thread halfway.
long_kernel = partial(kernel, nogil=True)
