"""Images in, geometry out: label files, the simulated annotator, collection plans, the
hand-eye-task calibration (eq. 10–12), localisation (eq. 3–4), auto-labelling and export.

Public API for the other packages: :class:`LabelSet` (``perception.labels``),
:class:`Dataset` / :class:`Sample` (``perception.dataset``), :class:`SimulatedAnnotator`
(``perception.annotator``), :func:`plan_collection` / :func:`capture_sample`
(``perception.collection``), :class:`Calibration` / :func:`calibrate` / :func:`choose_images`
(``perception.calibrate``), :func:`autolabel` (``perception.autolabel``), :func:`export_all`
(``perception.export``), and the steps in ``perception.workflow``.
"""
