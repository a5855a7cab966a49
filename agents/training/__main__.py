"""``python -m agents.training``: ``pbc-train`` (:func:`agents.training.pbc_train.main`)."""

from agents.training.pbc_train import main

main()
