"""The `ppam` console script (and `python -m server.cli.launch`): one BLAS thread, then the
command line.

Every process of ours runs numpy's and scipy's BLAS on one thread. Our matrices are small (an
identification's Jacobian, a calibration's fit), and OpenBLAS's pool of threads spins on the
other core after loading and after every call: about 0.2 s of CPU per process started, and a
fifth of the CPU of the identification and study tests (measured), taken from the real-time loop
and the other processes of a 2-core machine. OpenBLAS reads it when numpy loads, so it is set
before the command line's imports; the processes a command starts (the rig process, the study
workers) inherit it. A value set by the user is kept.
"""

from __future__ import annotations

import os
import sys


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from server.cli.main import main as run_command_line

    return run_command_line(argv)


if __name__ == "__main__":
    sys.exit(main())
