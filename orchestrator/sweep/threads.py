"""What every worker of a sweep's cluster does first."""

from __future__ import annotations

from distributed import Worker, WorkerPlugin


class PinThreads(WorkerPlugin):
    """Every worker runs numpy's BLAS and OpenMP pools on one thread: one case, one core."""

    def setup(self, worker: Worker) -> None:
        import numpy  # noqa: F401  (load the BLAS libraries first, so the limit covers them)
        import scipy.linalg  # noqa: F401
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
