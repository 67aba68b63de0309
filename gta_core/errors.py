"""Typed exceptions for the whole library.

Every error a user can cause derives from :class:`GTAError`. The CLI turns any
``GTAError`` into one ``error: ...`` line and exit code 2; the app turns it into
a notification. Messages say what was wrong, where (file and field), and what
would be right.
"""

from __future__ import annotations


class GTAError(Exception):
    """Base class of every user-facing error in gta_core."""


class FrameError(GTAError):
    """A frame directory, image, depth map or camera.json is malformed."""


class KeypointsError(GTAError):
    """A keypoints file is malformed, or a keypoint is outside the image."""


class SchemaError(GTAError):
    """A lifted skill or task YAML file fails validation."""


class BackboneError(GTAError):
    """A feature backbone is unknown, misconfigured or failed."""


class WeightsNotFoundError(BackboneError):
    """Model weights for a backbone are not present locally."""


class GroundingError(GTAError):
    """Keypoints or axes could not be grounded (no depth, degenerate axis...)."""


class DegenerateAxisError(GroundingError):
    """An axis has zero length or is parallel to a higher-priority axis."""


class RobotError(GTAError):
    """Base class of robot-model and controller errors."""


class RobotDescriptionError(RobotError):
    """A robot description (URDF or xacro) is malformed, or its chain, limits or links do not fit."""


class NoSolutionFound(RobotError):
    """A QP in the control cascade has no solution (infeasible)."""


class UnreachableTargetError(RobotError):
    """A controller target lies outside the robot's reachable workspace."""


class StepFailedError(RobotError):
    """A skill step ended without meeting its termination condition."""


class UploadError(GTAError):
    """An uploaded file is too large, of the wrong type, or unsafe."""


class SynthError(GTAError):
    """A synthetic-scene request is invalid (unknown class, bad count or image size)."""


class RecordingError(FrameError):
    """A recording (ROS 1 / ROS 2 bag, RealSense .bag) is unreadable, or lacks a topic, or holds bad data."""


class CameraError(GTAError):
    """A live camera is not available: its driver is not installed, or no device is connected."""
