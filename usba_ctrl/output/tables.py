"""CSV text of table rows (the ``--table`` outputs of ``inverse`` and ``grasp``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def rows_csv(rows: Sequence[dict[str, object]], columns: Sequence[str] = ()) -> str:
    """CSV text of ``rows`` (dicts of one shape): a header from the first row's keys (``columns``
    when there are no rows), floats at full precision, a non-finite float as an empty cell."""
    cols = list(rows[0]) if rows else list(columns)
    lines = [",".join(cols)]
    for r in rows:
        cells = []
        for k in cols:
            v = r[k]
            if isinstance(v, (float, np.floating)):
                cells.append(repr(float(v)) if math.isfinite(v) else "")
            else:
                cells.append(str(v))
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


__all__ = ["rows_csv"]
