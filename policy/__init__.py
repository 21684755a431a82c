"""Decisions, in layers (each imports only those before it): ``task`` (the taught task spec and
scene files), ``skills`` (the skill graph of eq. A-1, its node bodies, the coarse planner,
baselines 1–2), ``residual`` (eq. 8's residual policy, reward, curriculum, SAC training) and
``experiments`` (evaluation, embodied collection, ``reproduce``)."""
