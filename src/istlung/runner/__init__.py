"""Run many independent tasks (simulate-and-analyse runs) and collect every outcome.

:func:`run_tasks` is the one way a study executes its runs: on a local process pool
(a :class:`WorkerPool` kept across calls, or one per call), any executor, or a Dask
cluster, optionally into a resumable chunk store (:class:`ChunkStore`).
"""

from istlung.errors import Failure, RunError
from istlung.parameters._checks import scheduler_address as check_scheduler
from istlung.runner.local import WorkerPool, run_tasks
from istlung.runner.results import TaskResults
from istlung.runner.store import ChunkStore

__all__ = ["ChunkStore", "Failure", "RunError", "TaskResults", "WorkerPool",
           "check_scheduler", "run_tasks"]
