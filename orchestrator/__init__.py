"""Co-simulation master for FMI 2.0 Co-Simulation FMUs: slaves, systems, algorithms, observers.

The master and the Python FMUs it runs share one process, and their matrix products
are small: on a threaded BLAS pool a (10, 24) by (24, 513) complex product (the
radiator's step) takes 1.1 ms on 2 cores, on one thread 33 us. Importing the
orchestrator therefore pins the BLAS pool to one thread: a run takes one core.
"""

import numpy  # noqa: F401  (numpy and scipy load their BLAS libraries first, so that
import scipy.linalg  # noqa: F401  the limit below covers both)
from threadpoolctl import threadpool_limits

threadpool_limits(limits=1, user_api="blas")
