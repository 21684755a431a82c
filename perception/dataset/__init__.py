"""A dataset directory (``HOME/datasets/NAME``): its manifest and samples, label files, the
simulator's ground truth of each sample, and the collection plans of eq. 9 that fill it."""
