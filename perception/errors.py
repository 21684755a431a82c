"""Exceptions of the perception package; each message names the file and field that is wrong."""

from workcell.errors import Cm4rasseError


class PerceptionError(Cm4rasseError):
    """Base class of perception's errors."""


class LabelError(PerceptionError, ValueError):
    """A label file is malformed; the message names the image and the field."""


class DatasetError(PerceptionError, ValueError):
    """A collected dataset is missing or malformed."""


class CalibrationError(PerceptionError, ValueError):
    """The labels cannot determine a calibration (too few, collinear, or inconsistent)."""


class DetectorError(PerceptionError, ValueError):
    """A detector, its checkpoint or its training data is missing, malformed or inconsistent."""
