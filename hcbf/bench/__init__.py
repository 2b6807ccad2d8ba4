"""Benchmarks printing JSON (``hcbf bench ...``)."""
