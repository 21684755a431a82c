"""What runs the stack to figures: evaluation trials, embodied data collection, ``reproduce``
(the whole pipeline) and its report."""
