"""Grids of runs: `sarl compare` launches one training run per (task, method, seed) and reads them back."""
