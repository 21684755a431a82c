"""Hand-eye-task calibration (eq. 10–12): the least-squares fits as pure functions of arrays
(``fits``) and a dataset's calibration file (``calibration_file``)."""
