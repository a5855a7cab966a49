"""The formation followers' learners (:mod:`agents.formation.followers`): one policy shared by every follower
(parameter sharing) as a residual on the formation PBC or as its certified damping learner, trained through an SB3
``VecEnv`` of all followers of all formation copies.
"""
