"""Trajectories, returns-to-go, normalizers, window sampling and dataset I/O."""
