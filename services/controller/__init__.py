"""Controller: the performance controller of Eq. 5-8 and the task trajectories."""
