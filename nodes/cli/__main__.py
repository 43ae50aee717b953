"""`python -m vhfi.nodes.cli`: the same as the `vhfi` console script."""

import sys

from vhfi.nodes.cli.main import main

sys.exit(main())
