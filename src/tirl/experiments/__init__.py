"""Experiments at scale: grid files (grid.py), the results database (store.py), where jobs run (backends.py)."""
