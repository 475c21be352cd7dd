"""Fetch the fast BLASFEO/HPIPM for this CPU (x86-64 Haswell or ARMv8A) into the venv.

A thin wrapper, for use before the package is installed (``scripts/setup_venv.sh``): the code
is :mod:`dq_nmpc_ros.common.fast_hpipm` (standard library only), also installed as the
console script ``fetch_fast_hpipm``. Always exits 0. Usage: ``python
scripts/fetch_fast_hpipm.py [--machine M] [--dest DIR] [--cache DIR] [--download-only]``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dq_nmpc_ros.common.fast_hpipm import main  # noqa: E402

if __name__ == '__main__':
    sys.exit(main())
