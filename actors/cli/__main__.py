"""`python -m zendyn.actors.cli ...`: the `zendyn` command (local workers start this way)."""

import sys

from zendyn.actors.cli import main

sys.exit(main())
