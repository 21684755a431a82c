"""The methods of the evaluation (Table III) by name, apart from what runs them, so that the
command line and the server's job models name the same methods without loading a simulator.

- ``base``, ``b1``, ``spiral``: the skill graph alone (the base policy; baseline 1 open-loop;
  the detector's pose and a spiral search, which is not the paper's);
- ``b2``: baseline 2, the taught pose corrected by an eye-in-hand offset classifier;
- ``ours``, ``b3``, ``b4``, ``b5``: the residual policies of :mod:`policy.residual.methods`.
"""

from typing import Literal, get_args

ModelFree = Literal["base", "b1", "spiral"]
Classified = Literal["b2"]
Residual = Literal["ours", "b3", "b4", "b5"]
Method = Literal[ModelFree, Classified, Residual]
#: What ``reproduce`` can evaluate: the methods whose models its own run trains.
Reproducible = Literal["base", "b1", "spiral", "b2", "ours"]
#: Where an evaluation reads the board pose: the simulator's, the global detector's, the taught.
PoseSource = Literal["oracle", "detector", "taught"]
#: How the detector's boxes become the board pose: every box at once, or the paper's eq. 3-4.
Localisation = Literal["joint", "eq34"]
Cell = Literal["semi_structured", "classroom"]

MODEL_FREE: tuple[str, ...] = get_args(ModelFree)
CLASSIFIED: tuple[str, ...] = get_args(Classified)
RESIDUAL: tuple[str, ...] = get_args(Residual)
ALL: tuple[str, ...] = get_args(Method)
REPRODUCIBLE: tuple[Reproducible, ...] = get_args(Reproducible)
POSE_SOURCES: tuple[str, ...] = get_args(PoseSource)
LOCALISATIONS: tuple[str, ...] = get_args(Localisation)
CELLS: tuple[str, ...] = get_args(Cell)
