"""The steps the CLI and the dashboard run on a dataset directory: labelling, calibration,
self-calibration and auto-labelling (``labelling_steps``); the rendered pre-training set
(``pretraining_set``), the detector runs (``detector_runs``) and their metrics
(``detector_metrics``)."""
