"""Active control of the radiated sound, pure numpy: the linear model and its solvers.

Once the contact force is given, the plate and the radiator are linear and time
invariant, so the radiated energy is a quadratic form in the active-force record
(``quadratic``). ``lms`` holds the thesis's LMS (its eqs. 2.43 to 2.46) in its own
time-domain form and in a fast form with the same iterates; ``optimum`` the
accelerated iteration (conjugate gradient) and the exact optimum, with the options
of a late start, an effort penalty and a peak-force limit.
"""
