"""The simulator: scenes, a CPU ray-casting renderer, both controllers, and a recorder."""
