"""Edges of the flight replay: raw logs, MCAP, Rerun, the ``replay`` command line."""

from estimator import __version__

__all__ = ["__version__"]
