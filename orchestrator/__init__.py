"""Co-simulation master for FMI 2.0 Co-Simulation FMUs: slaves, systems, algorithms, observers.

The master and the Python FMUs it runs share one process, and their matrix products
are small: on a threaded BLAS pool a (10, 24) by (24, 513) complex product (the
radiator's step) takes 1.1 ms on 2 cores, on one thread 33 us. Importing the
orchestrator therefore pins the BLAS pool to one thread: a run takes one core. The
pools loaded by then (numpy's) are limited at once; one loaded later (scipy's, which a
default run never imports: it would cost half a second of start-up) starts with the
OPENBLAS_NUM_THREADS set here.
"""

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # for the BLAS libraries loaded from now on

import numpy  # noqa: E402, F401  (loads numpy's BLAS library, limited below)
from threadpoolctl import threadpool_limits  # noqa: E402

threadpool_limits(limits=1, user_api="blas")
