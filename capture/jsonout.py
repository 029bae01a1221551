"""The CLI's ``--json`` output: strict JSON (RFC 8259), which has no NaN or Infinity.

Undefined figures (a CIoU without contact frames, a stage that did not run) are NaN inside the
library; on the way out they become ``null``, so that any JSON parser reads the output.
"""
from __future__ import annotations

import json
import math


def finite_or_none(x):
    """``x`` with every non-finite float (NaN, +-inf) replaced by None, numpy scalars and
    arrays as Python numbers and lists, recursively through dicts, lists and tuples."""
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):      # numpy scalar or array
        x = x.tolist()
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_none(v) for v in x]
    return x


def dumps(obj, **kwargs) -> str:
    """``json.dumps`` of ``finite_or_none(obj)`` that refuses NaN (``allow_nan=False``);
    ``kwargs`` as for ``json.dumps`` (``indent``, ``default``)."""
    return json.dumps(finite_or_none(obj), allow_nan=False, **kwargs)
