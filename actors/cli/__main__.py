"""`python -m zendyn.actors.cli ...`: the `zendyn` command (local workers start this way)."""

from zendyn.actors.cli import console

console()
