"""Training loops, one module per algorithm (each a command of :mod:`occmatch_train.methods`),
and what they share: the TRPO iteration and the imitation loop (``common``), the starting
policy of an imitation run (``initial_policy``) and the end of a training command
(``results``)."""
