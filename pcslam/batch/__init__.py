"""Many runs at once: a grid of inputs x seeds x config variants on Dask distributed
(``pcslam batch``), and the Dask layer the benches share (:func:`run_tasks`).

:mod:`pcslam.batch.cluster` runs independent tasks on a local cluster of processes or a
real cluster's scheduler; :mod:`pcslam.batch.spec` reads and expands a batch spec;
:mod:`pcslam.batch.runner` runs it into one folder per run and one table of all.
"""

from pcslam.batch.cluster import Outcome, ScriptTask, dask_client, map_tasks, run_tasks
from pcslam.batch.runner import BatchResult, run_batch
from pcslam.batch.spec import BatchSpec, read_spec

__all__ = [
    "BatchResult",
    "BatchSpec",
    "Outcome",
    "ScriptTask",
    "dask_client",
    "map_tasks",
    "read_spec",
    "run_batch",
    "run_tasks",
]
