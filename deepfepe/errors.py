"""Error types that the stage commands report as one line. They live apart from the modules that
raise them so that `deepfepe <stage>` can catch them without importing torch for every stage."""
from __future__ import annotations


class CheckpointError(RuntimeError):
    """A checkpoint file is unreadable or belongs to another configuration."""


class LabelsFileError(OSError):
    """A pseudo-label file is missing or unreadable."""
