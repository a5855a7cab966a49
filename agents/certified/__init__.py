"""The certified learners: every policy they can produce, trained or not, keeps Theorem 1's energy balance under the
nominal model. :mod:`agents.certified.damping` learns the PBC's damping matrix C(o) ≻ 0 (``pbc-train --mode
damping``); :mod:`agents.certified.shaping` searches a learned potential w_φ ≥ 0 by CMA-ES (``pbc-train --mode
shaping``). The formation followers' certified learner is :class:`agents.formation.followers.FollowerDampingVecEnv`.
"""
