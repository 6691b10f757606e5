"""A generic FMI 2.0 co-simulation master, in libcosim's words.

``slave`` (one FMU instance), ``ssp`` (systems, read and written as SSP 1.0),
``algorithms`` (who steps when), ``observers`` (what is recorded), ``manipulators``
(changes applied at given times), ``simulate`` (any FMU or system at a fixed step),
``local`` (pythonfmu slaves run in process), ``interop`` (libcosim), ``fmi_env``
(the environment C importers need), ``protocols`` (the interfaces the parts plug into).
Nothing here knows about impacts.
"""
