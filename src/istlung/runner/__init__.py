"""Run many independent tasks (simulate-and-analyse runs) and collect every outcome.

One function, :func:`run_tasks`, is the only way a study executes its runs: on a
local process pool (default; a :class:`WorkerPool` given as ``executor=`` keeps
its workers across calls) or a Dask distributed cluster (``scheduler=``),
optionally writing every chunk of results to a resumable chunk store
(``store=``, :mod:`istlung.runner.store`).
"""

from istlung.errors import RunError
from istlung.runner.local import WorkerPool, check_scheduler, run_tasks
from istlung.runner.results import Failure, TaskResults
from istlung.runner.store import ChunkStore

__all__ = ["ChunkStore", "Failure", "RunError", "TaskResults", "WorkerPool",
           "check_scheduler", "run_tasks"]
