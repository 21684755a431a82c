"""Images in, geometry out: label files, the simulated annotator, collection plans, the
hand-eye-task calibration (eq. 10–12), localisation (eq. 3–4), auto-labelling and export, and
the two detectors (eq. 2, 5): pre-training set, training, evaluation, pose and attention.

Public API for the other packages: :class:`LabelSet` (``perception.labels``),
:class:`Dataset` / :class:`Sample` (``perception.dataset``), :class:`SimulatedAnnotator`
(``perception.annotator``), :func:`plan_collection` / :func:`capture_sample`
(``perception.collection``), :class:`Calibration` / :func:`calibrate` / :func:`choose_images`
(``perception.calibrate``), :func:`autolabel` (``perception.autolabel``), :func:`export_all`
(``perception.export``), the steps in ``perception.workflow``; :class:`Detector`
(``perception.detector``), :class:`DetectorPose` / :class:`DetectorAttention`
(``perception.localisation``, shaped like ``policy``'s PoseSource / AttentionSource), and the
detector steps in ``perception.detector_workflow``.
"""
