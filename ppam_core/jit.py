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

kernel = partial(njit, cache=True, error_model="numpy", fastmath={"contract", "arcp"})
