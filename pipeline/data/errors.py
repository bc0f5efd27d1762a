"""Errors of bad input data and the ``on_bad_record`` policy.

- :class:`DataError` (a ``ValueError``) names the file, the record and the field of
  every bad input; ``reason`` is a short key used to count skipped records.
- :class:`BadRecords` applies ``on_bad_record`` ("error": raise, "skip": count + log).
- :func:`read_json`: a JSON file, with a :class:`DataError` when missing or malformed.
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


ON_BAD_RECORD = ("error", "skip")


class DataError(ValueError):
    """Bad input data; the message names the file, the record and the field.

    Attributes:
        file: the offending file (or folder).
        record: the record inside it (index, id), or None.
        field: the field inside the record, or None.
        message: what is wrong (without the file / record / field prefix).
        reason: short machine key (``missing_image``, ``empty_mask``, ...) used to
            count skipped records in ``meta.json``.
    """

    def __init__(
        self,
        file: Any,
        record: Any = None,
        field: str | None = None,
        message: str = "",
        reason: str = "bad_record",
    ) -> None:
        self.file = str(file)
        self.record = None if record is None else str(record)
        self.field = field
        self.reason = reason
        self.message = message
        where = [self.file]
        if self.record is not None:
            where.append(f"record {self.record}")
        if field is not None:
            where.append(f"field {field}")
        super().__init__(": ".join(where) + ": " + message)


class BadRecords:
    """The ``on_bad_record`` policy: raise, or skip + count + log.

    Args:
        on_bad_record: ``"error"`` (raise the :class:`DataError`) or ``"skip"``.
        what: label used in log messages (e.g. ``"import cub"``).
    """

    def __init__(self, on_bad_record: str, what: str = "data") -> None:
        if on_bad_record not in ON_BAD_RECORD:
            raise ValueError(
                f"on_bad_record: expected one of {list(ON_BAD_RECORD)}, got {on_bad_record!r}"
            )
        self.mode = on_bad_record
        self.what = what
        self.counts: Counter[str] = Counter()
        self.examples: list[str] = []

    def __call__(self, err: DataError) -> None:
        """Handle one bad record: re-raise in ``error`` mode, else count and log it."""
        if self.mode == "error":
            raise err
        self.counts[err.reason] += 1
        if len(self.examples) < 20:
            self.examples.append(str(err))
        logger.warning("%s: skipped bad record: %s", self.what, err)

    @property
    def total(self) -> int:
        """Number of skipped records."""
        return int(sum(self.counts.values()))

    def summary(self) -> dict:
        """``{"skipped": {reason: n}, "skipped_total": n, "skipped_examples": [...]}``."""
        return {
            "skipped": dict(sorted(self.counts.items())),
            "skipped_total": self.total,
            "skipped_examples": list(self.examples),
        }


def read_json(path: str | os.PathLike, field: str | None = None) -> Any:
    """Read a JSON file; a missing or malformed file raises :class:`DataError`."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, None, field, "missing file", reason="missing_file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(
            path, None, field, f"unreadable JSON ({e})", reason="unreadable_file"
        ) from None
