"""Device drivers: bytes <-> typed messages, nothing else."""
