"""The impact application on the co-simulation master.

``scenario`` (scenario files), ``system`` (the FMUs wired as an impact system),
``multirate`` (the impact algorithm: 1 us through a contact, 0.2 ms otherwise),
``stops`` (stop conditions on sphere energy and radiated sound), ``run`` (a scenario
run with its records), ``result``, ``manifest``, ``replay``, ``figures``, ``fmus``
(the FMUs' specs, the one-block ImpactSystem among them) and ``impact_system`` (that
FMU's slave).
"""
