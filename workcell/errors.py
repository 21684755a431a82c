"""Exceptions of the workcell package; every message says what was wrong and what is allowed."""


class Cm4rasseError(Exception):
    """Base class of the project's own errors (a clear message, never a traceback to a user)."""


class ConfigError(Cm4rasseError, ValueError):
    """A configuration value is out of its valid range or inconsistent with another."""


class KinematicsError(Cm4rasseError):
    """Inverse kinematics found no solution within tolerance."""
