"""What the local workers' fork server imports once (zendyn.actors.shells.processes): the
`zendyn worker` command with everything it imports, and the compiled kernels loaded, so a
worker forked from it starts with them rather than loading them again (about 1 s of CPU).
Importing this module does that, and names the process so in `ps`: that is its one job."""

from setproctitle import setproctitle
from zendyn.actors.cli import runtime  # noqa: F401  (the worker's command, and its imports)
from zendyn.schema.compute.kernels import compile_kernels

setproctitle("zendyn fork server (local workers)")
compile_kernels()
