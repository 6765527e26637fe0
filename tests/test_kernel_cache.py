"""The kernels' on-disk cache (ppam_core/jit.py)."""

import subprocess
import sys

from ppam_core import jit
from ppam_core.simulate import simulate_kernel


def test_kernel_caches_are_stamped_with_the_whole_package_so_an_edit_elsewhere_recompiles() -> None:
    """numba validates a cached kernel against its own file; the package stamp makes an edit of a
    kernel it calls from another file (plant.py for simulate_kernel) count. By hand, 20 Dec 2026:
    with the gravity term of plant.py scaled by 1.01, `simulate` gave the old records before this
    stamp and new ones after it."""
    locator = simulate_kernel._cache._impl.locator
    assert isinstance(locator, jit._PackageStamped)
    assert locator.get_source_stamp()[1] == jit.PACKAGE_DIGEST == jit.package_digest()


def test_running_a_cached_kernel_leaves_scipy_linalg_unimported_and_np_dot_still_compiles() -> None:
    """numba's BLAS probe imported all of scipy.linalg (~0.2 s) at the first dispatch of any
    kernel; jit.py makes it ask only whether scipy.linalg is installed. In a fresh interpreter:
    a simulation imports no scipy.linalg, numba still knows BLAS is there, and a kernel that does
    call BLAS compiles it and gives the product."""
    script = (
        "import sys\n"
        "import numpy as np\n"
        "from numba import njit\n"
        "from ppam_core.studies.runs import load_kernels\n"
        "load_kernels()\n"
        "import numba.np.arraymath as arraymath\n"
        "print('scipy.linalg' in sys.modules, arraymath._HAVE_BLAS)\n"
        "product = njit(lambda a, b: np.dot(a, b))(np.arange(6.0).reshape(2, 3), np.ones(3))\n"
        "print(product.tolist(), 'scipy.linalg' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.split("\n")[:2] == ["False True", "[3.0, 12.0] True"], done.stdout + done.stderr
