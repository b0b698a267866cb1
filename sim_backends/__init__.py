"""Plant models: pure physics, deterministic given a seed. Imports nothing of hil/drivers/vision."""
