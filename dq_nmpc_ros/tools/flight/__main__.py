"""``python -m dq_nmpc_ros.tools.flight ...``: see :mod:`dq_nmpc_ros.tools.flight`."""

import sys

from dq_nmpc_ros.tools.flight.cli import main

sys.exit(main())
