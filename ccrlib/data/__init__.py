"""Datasets: the simulated equilibrium grids, the marker-recording file format and its loader, and the
synthetic hardware proxy that stands in for the paper's lab measurements. Builds on model and solve."""
