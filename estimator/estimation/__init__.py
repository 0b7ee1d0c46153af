"""Estimation: pseudo-measurements (6), least squares (7), the filter (12) and smoother (13), the
UKF, and the pipeline that chains them.
"""
