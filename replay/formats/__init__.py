"""Text formats at the edge: telemetry CSV, orbit files (TLE, ephemeris CSV, CCSDS OEM),
spacecraft.toml, CSV writing.
"""
