"""The cell's state as recording messages: what one 120 Hz tick packs (``cell_sample``) and the
tick observer that feeds a ``Recorder`` (``telemetry``)."""
