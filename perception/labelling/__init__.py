"""Labels beyond the k manual ones: the simulated annotator, auto-labelling every image from
the calibration, a person's review of the auto-labels, and the YOLO / COCO export."""
