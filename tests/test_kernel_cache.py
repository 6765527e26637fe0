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


def test_after_the_warm_up_a_study_an_identification_and_a_valve_verdict_compile_nothing() -> None:
    """`make setup` runs warm_kernels so that no first use pays a compile (seconds of CPU each, in
    every process that got there first). In a fresh interpreter: the warm-up loads the cache,
    then the product's Python-side calls of kernels, with other inputs than the warm-up's, and
    the torque column of a run's one-row last chunk, add no specialisation to any kernel."""
    script = (
        "import sys\n"
        "from numba.core.registry import CPUDispatcher\n"
        "from server.cli.warm_kernels import warm_kernels\n"
        "def specialisations():\n"
        "    return {f'{m}.{n}': len(d.overloads) for m, mod in list(sys.modules.items()) if m.startswith('ppam_core')\n"
        "            for n, d in vars(mod).items() if isinstance(d, CPUDispatcher)}\n"
        "warm_kernels()\n"
        "before = specialisations()\n"
        "from ppam_core.config import load_config\n"
        "from ppam_core.identification.record import record_from_columns\n"
        "from ppam_core.identification.replay import replay, window_starts\n"
        "from ppam_core.params import calculated_ps_for, plant_params, resolve\n"
        "from ppam_core.records import COLUMNS\n"
        "from ppam_core.simulate import simulate\n"
        "from ppam_core.studies.chirp import chirp_config, stiffness_course\n"
        "from ppam_core.studies.free_oscillation import linearised_hz\n"
        "from server.control.plans import ValveTestPlan\n"
        "from server.control.valve_test import expected_slope_bar_s\n"
        "cfg = load_config(sets=['trajectory.frequency_hz=1.5', 'run.duration_s=2', 'energy.start_s=0.5'])\n"
        "calculated_ps_for(cfg)\n"
        "calculated_ps_for(chirp_config(cfg, 'calculated'))\n"
        "linearised_hz(cfg, 22.0)\n"
        "stiffness_course(chirp_config(cfg, 'online'), sample_time_s=0.5)\n"
        "expected_slope_bar_s(resolve(cfg), ValveTestPlan(muscle=2, signal='exhaust_a'), 3.0, 0.1)\n"
        "rec = record_from_columns('run', COLUMNS, simulate(cfg).records, cfg)\n"
        "replay(rec, window_starts(rec), plant_params(cfg), cfg.model.pneumatics.valve_delay_s)\n"
        "import numpy as np\n"
        "from ppam_core.params import joint_params\n"
        "from server.control.executor import _fill_torque\n"
        "_fill_torque(np.zeros((1, len(COLUMNS))), 0, 1, joint_params(cfg))  # a run's last chunk, one row\n"
        "after = specialisations()\n"
        "print(sorted(k for k in after if after[k] != before.get(k, 0)))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout + done.stderr


def test_the_numba_internals_ppam_core_jit_extends_are_the_ones_of_the_pinned_range() -> None:
    """ppam_core/jit.py adds cache locators and wraps numba's BLAS probe through numba internals;
    pyproject.toml pins numba to the range they were written against. A numba that moved them
    fails here, by name, before any kernel misbehaves."""
    import inspect

    import numba
    from numba.core import caching
    from numba.np import linalg

    major_minor = tuple(int(x) for x in numba.__version__.split(".")[:2])
    assert (0, 68) <= major_minor < (0, 69), f"numba {numba.__version__}: outside the range ppam_core/jit.py was tested on"
    assert isinstance(caching.CacheImpl._locator_classes, list)
    for base in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator, caching.UserWideCacheLocator):
        assert list(inspect.signature(base.from_function).parameters) == ["py_func", "py_file"], base
        assert list(inspect.signature(base.get_source_stamp).parameters) == ["self"], base
    ours = [c for c in caching.CacheImpl._locator_classes if c.__name__.startswith("PackageStamped")]
    assert len(ours) == 3 and caching.CacheImpl._locator_classes[:3] == ours  # tried before numba's own
    assert callable(linalg.ensure_blas) and list(inspect.signature(linalg.ensure_blas).parameters) == []
