"""Co-simulation master for FMI 2.0 Co-Simulation FMUs: slaves, systems, algorithms, observers.

The master and the Python FMUs it runs share one process, and their matrix products
are small: a (10, 24) by (24, 513) complex product (the radiator's step) is much
slower on a threaded BLAS pool than on one thread. Importing the orchestrator
therefore pins the BLAS pool to one thread: a run takes one core. The pools loaded by
then (numpy's) are limited at once; one loaded later (scipy's, which a default run
never imports: it would slow start-up) starts with the OPENBLAS_NUM_THREADS set here.
"""

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # for the BLAS libraries loaded from now on

import numpy  # noqa: F401  (loads numpy's BLAS library, limited below)
from threadpoolctl import threadpool_limits

threadpool_limits(limits=1, user_api="blas")
