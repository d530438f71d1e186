"""Simulated Gen3: contact scenarios, MuJoCo rollout, sensor noise."""
