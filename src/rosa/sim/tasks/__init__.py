"""rosa.sim.tasks."""
