"""Prefect flows that calibrate vehicles end to end and run by themselves after each mission.

May import: calibration, storage, reports, prefect, the standard library.
"""
