"""Rerun: the scene, columnar logging and the blueprint."""
