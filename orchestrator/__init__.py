"""Co-simulation master for FMI 2.0 Co-Simulation FMUs: slaves, systems, algorithms, observers."""
