"""The kernels' on-disk cache (ppam_core/jit.py)."""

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
