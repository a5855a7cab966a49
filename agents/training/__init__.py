"""``pbc-train`` and what it is made of: the command (:mod:`agents.training.pbc_train`, also
``python -m agents.training``), the argument checks of the project's commands (:mod:`agents.training.arguments`),
the training-only rewards (:mod:`agents.training.rewards`), the mixture of scenarios in one vector env
(:mod:`agents.training.mixture`) and the resumable training states (:mod:`agents.training.checkpoint`).
"""
