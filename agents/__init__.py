"""Residual reinforcement-learning agents on top of the PBC baselines (stable-baselines3 + torch)."""
