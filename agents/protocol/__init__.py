"""The comparison protocol of the learners against the PBC (``python -m agents.protocol.compare``,
:mod:`agents.protocol.compare`): the grid's vocabulary (:mod:`agents.protocol.grid`), the rliable statistics of
its tables (:mod:`agents.protocol.statistics`) and the Ray backend (:mod:`agents.protocol.sweep`).
"""
