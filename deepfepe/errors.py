"""Error types that the stage commands report as one line. They live apart from the modules that
raise them (which re-export them) so that `deepfepe <stage>` catches them without importing torch,
and without every stage's code depending on, say, the shapes generator (deepfepe/code_deps.py)."""
from __future__ import annotations


class UserError(Exception):
    """An error the user can fix (a bad argument, a missing input); printed as one line without a traceback."""


class CheckpointError(RuntimeError):
    """A checkpoint file is unreadable or belongs to another configuration."""


class LabelsFileError(OSError):
    """A pseudo-label file is missing or unreadable."""


class ShapesFileError(OSError):
    """A synthetic-shapes HDF5 file is missing, truncated, of another version or inconsistent."""


class CacheError(OSError):
    """A cache file is missing, truncated, of another format version, or inconsistent."""


class KittiLayoutError(FileNotFoundError):
    """A KITTI-layout dataset is missing a file or has inconsistent contents."""
