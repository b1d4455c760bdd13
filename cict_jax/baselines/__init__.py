"""Reference trajectories to compare the learned models with (kinematic extrapolations of the
state at t0)."""
