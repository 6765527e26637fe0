"""The lab's processes: the `ppam` commands, the web process, the rig process, the study workers.

Every process of ours runs numpy's and scipy's BLAS on one thread. Our matrices are small (an
identification's Jacobian, a calibration's fit), and OpenBLAS's pool of threads spins on the
other core after loading and after every call: about 0.2 s of CPU per process started, and a
fifth of the CPU of the identification and study tests (measured), taken from the real-time loop
and the other processes of a 2-core machine. Set before numpy loads; the processes we start
inherit it. A value set by the user is kept.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
