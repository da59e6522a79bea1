"""``python -m bridge.runlog``: see `bridge.runlog.cli`."""

import sys

from bridge.runlog.cli import main

sys.exit(main())
