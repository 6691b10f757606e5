"""The thesis study: paths, identification, verification, learning, report."""
