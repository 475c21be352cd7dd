"""Experiments that reproduce the paper: ``python -m dq_nmpc_ros.experiments``.

Importing this package, before numpy is loaded, sets one BLAS thread per process (unless
the environment says otherwise); the process-pool workers inherit it. With OpenBLAS's
default of one thread per core, two workers on two cores oversubscribe the machine:
sqp-iterations with DAQP (numpy condensing) ran 8-20x slower, median 1161 against 140 ms.
"""

import os

for _variable in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_variable, '1')
