"""Numerics of the flight replay: time and frames, orbit, fields, motion models, estimation.

Pure functions and small dataclasses over numpy arrays; SI units at every public API.
"""

__version__ = "0.1.0"
