"""Benchmarks: ``python -m bench`` runs them all; ``python -m bench NAME`` runs one."""
