"""The ``toy_trajectories`` dataset: analytic driving-like trajectories with rendered maps."""
