"""What the local workers' fork server imports once (zendyn.actors.shells.processes): a
worker's modules (zendyn.actors.shells.worker_process and all it imports) and the compiled
kernels, loaded, so that a worker forked from it starts with them rather than loading them
again (about 1 s of CPU). Importing this module does that, and names the process so in
`ps`: that is its one job."""

from setproctitle import setproctitle
from zendyn.actors.shells import worker_process  # noqa: F401  (a worker, and its imports)
from zendyn.schema.compute.kernels import compile_kernels

setproctitle("zendyn fork server (local workers)")
compile_kernels()
