"""Dataset importers: producers of replayable MCAP logs from datasets recorded by others.

Each importer reads a dataset's own files, checks every line, and writes the project's topics
(``logs.topics``) with :class:`logs.Recorder` in offline mode, so one import is byte-identical
to the next. See docs/datasets.md.

- :mod:`hil_mocks.datasets.mrclam`: UTIAS MRCLAM (Leung et al., 2011).
"""

from hil_mocks.datasets.errors import (
    DatasetError,
    DatasetFileError,
    DatasetLineError,
    NoiseEstimateError,
)

__all__ = ["DatasetError", "DatasetFileError", "DatasetLineError", "NoiseEstimateError"]
