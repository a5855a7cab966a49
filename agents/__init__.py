"""Residual reinforcement-learning agents on top of the PBC baselines (stable-baselines3 + torch).

``residual`` (the residual wrappers, learner memory, passivity guard, saved agents), ``train`` (``pbc-train``),
``multi_agent`` (the formation followers' shared residual), ``compare`` and ``sweep`` (the comparison protocol,
serial or on Ray), ``arguments`` (the CLIs' argument checks). The top layer: it uses ``pbc_envs``, ``baselines``
and ``pbc_eval``; ``pbc_eval`` loads its saved agents through the ``pbc_eval.policy_loaders`` entry point.
"""
