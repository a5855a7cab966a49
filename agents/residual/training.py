"""Stable-Baselines3 model helpers for residual training: the zero last actor layer that makes an untrained residual
agent its PBC bit for bit (:func:`zero_init_residual`) and the actor burn-in callback that lets the critic learn the
value of the PBC first (:class:`ActorBurnIn`). The algorithms by name: :func:`agents.saved.algorithms`.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["zero_init_residual", "ActorBurnIn"]


def zero_init_residual(model: Any, initial_log_std: float | None = -1.0) -> Any:
    """Zero the last actor layer of an SB3 SAC, TD3 or PPO model so its deterministic action is exactly 0.

    SAC: ``actor.mu`` weights and bias = 0 (tanh(0) = 0); the state-dependent ``log_std`` layer gets zero weights
    and bias ``initial_log_std`` (exploration std e^{initial_log_std} before the squash). TD3: the last ``Linear``
    of ``actor.mu`` and of ``actor_target.mu``. PPO: ``action_net`` = 0 and ``log_std`` = ``initial_log_std``.
    ``initial_log_std=None`` leaves the exploration noise as SB3 initialised it. Returns ``model``.
    """
    import torch

    policy = model.policy
    with torch.no_grad():
        if hasattr(policy, "action_net"):  # PPO / A2C
            policy.action_net.weight.zero_()
            policy.action_net.bias.zero_()
            if initial_log_std is not None:
                policy.log_std.fill_(initial_log_std)
        elif hasattr(policy.actor, "log_std"):  # SAC
            policy.actor.mu.weight.zero_()
            policy.actor.mu.bias.zero_()
            if initial_log_std is not None and isinstance(policy.actor.log_std, torch.nn.Linear):
                policy.actor.log_std.weight.zero_()
                policy.actor.log_std.bias.fill_(initial_log_std)
        else:  # TD3 / DDPG
            for actor in (policy.actor, policy.actor_target):
                last = [layer for layer in actor.mu if isinstance(layer, torch.nn.Linear)][-1]
                last.weight.zero_()
                last.bias.zero_()
    return model


def _actor_parameters(model: Any) -> list:
    policy = model.policy
    if hasattr(policy, "action_net"):  # PPO: the actor branch of the shared optimizer
        params = list(policy.action_net.parameters()) + [policy.log_std]
        params += list(policy.mlp_extractor.policy_net.parameters())
        if not policy.share_features_extractor:
            params += list(policy.pi_features_extractor.parameters())
        return params
    return list(policy.actor.parameters())


class ActorBurnIn(BaseCallback):
    """SB3 callback: keep the actor fixed for the first ``steps`` env steps while the critic trains.

    The optimizers that hold actor parameters drop those parameters' gradients before each step during the
    burn-in (so Adam leaves them, and its moments, untouched); after ``steps`` training proceeds normally.
    """

    def __init__(self, steps: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(steps, bool) or int(steps) != steps or steps < 0:
            raise ValueError(f"burn-in steps must be an integer >= 0, got {steps!r}")
        self.steps = int(steps)

    def _on_training_start(self) -> None:
        actor_params = {id(p) for p in _actor_parameters(self.model)}
        modules = self.model.policy.modules()
        optimizers = {id(module.optimizer): module.optimizer for module in modules if hasattr(module, "optimizer")}
        self._restore = []
        for optimizer in optimizers.values():
            owned = [p for group in optimizer.param_groups for p in group["params"] if id(p) in actor_params]
            if owned:
                self._restore.append((optimizer, optimizer.step))
                optimizer.step = self._gated(optimizer.step, owned)

    def _on_training_end(self) -> None:
        for optimizer, step in self._restore:
            optimizer.step = step
        self._restore = []

    def _gated(self, step, params):
        def gated_step(*args, **kwargs):
            if self.model.num_timesteps < self.steps:
                for p in params:
                    p.grad = None
            return step(*args, **kwargs)

        return gated_step

    def _on_step(self) -> bool:
        return True
