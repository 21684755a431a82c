"""The skill graph (eq. A-1) and its node bodies: deployment (Alg. 1), pick-and-place for
collection, the coarse planner (eq. 6–7), the model-based baselines, and the events a run logs."""
