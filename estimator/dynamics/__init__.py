"""Attitude motion: the models (2)-(5) of docs/method.md with their step maps and Jacobians, and
formula (1).
"""
