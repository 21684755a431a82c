"""Images in, geometry out, in layers (each imports only those before it):

- ``dataset``: a dataset directory (``directory``), its label files (``label_set``), the
  simulator's ground-truth labels (``ground_truth``), collection plans (eq. 9,
  ``collection_plan``);
- ``calibration``: the least-squares fits of eq. 10–12 (``fits``) and the calibration file of a
  dataset (``calibration_file``);
- ``labelling``: the simulated annotator, auto-labelling from a calibration, a person's review,
  YOLO / COCO export;
- ``detector``: the CenterNet-style detector of eq. 2 and 5 (network, targets, data, model,
  training);
- ``localisation``: eq. 3–4's board pose and eq. 5's attention box from a detector;
- ``workflow``: the steps the CLI and the dashboard run on a dataset directory (labelling,
  calibration, self-calibration, auto-labelling; pre-training set, detector runs, metrics).

``errors``, ``json_files`` (atomic JSON files) and ``boxes`` are shared by all of them.
"""
