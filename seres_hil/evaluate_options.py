"""The options of ``seres-hil evaluate --eim-option`` and ``--eim-lsq-option``: ``KEY=VALUE`` text, checked.

``OPTION_KINDS`` says which keys each method takes and the kind of value; ``parse_options`` turns the
strings into the method's keyword options (angles in degrees) or raises ValueError naming the bad one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: The options ``--eim-option`` / ``--eim-lsq-option`` accept, with the kind of value each takes.
OPTION_KINDS: dict[str, dict[str, str]] = {
    "eim": {
        "solver": "closed|companion|newton",
        "rounds": "int|none",
        "min_intersections": "int",
        "point_tol": "float",
        "n_starts": "int",
        "deflate": "bool",
        "max_iter": "int",
        "oor_axes": "A,B",
    },
    "eim-lsq": {
        "geometry": "detector|flat",
        "oor_mode": "ellipse|outside",
        "min_samples": "int",
        "n_best": "int",
        "max_iter": "int",
        "x0": "YAW,PITCH",
        "bounds_deg": "Y0,Y1,P0,P1",
        "oor_axes": "A,B",
    },
}


def parse_options(method: str, pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings -> the keyword options of a method, checked against `OPTION_KINDS`."""
    flag = f"--{method}-option"
    kinds = OPTION_KINDS[method]
    out: dict[str, Any] = {}
    for text in pairs:
        key, sep, val = text.partition("=")
        key, val = key.strip().replace("-", "_"), val.strip()
        if not sep or key not in kinds:
            raise ValueError(f"{flag} {text!r}: expected KEY=VALUE with KEY one of {', '.join(kinds)}")
        kind = kinds[key]
        try:
            if "|" in kind and not kind.startswith("int"):
                if val not in kind.split("|"):
                    raise ValueError
                out[key] = val
            elif kind == "int|none":
                out[key] = None if val.lower() == "none" else int(val)
            elif kind == "int":
                out[key] = int(val)
            elif kind == "float":
                out[key] = float(val)
            elif kind == "bool":
                out[key] = {"true": True, "1": True, "false": False, "0": False}[val.lower()]
            else:
                nums = tuple(float(v) for v in val.split(","))
                if len(nums) != len(kind.split(",")) or not all(np.isfinite(nums)):
                    raise ValueError
                if key == "oor_axes" and min(nums) <= 0:
                    raise ValueError
                out[key] = nums
        except (ValueError, KeyError):
            raise ValueError(f"{flag} {key}={val!r}: expected {kind}") from None
        if kind in ("int", "int|none") and out[key] is not None and out[key] < (0 if key == "rounds" else 1):
            raise ValueError(f"{flag} {key}={val!r}: must be at least {0 if key == 'rounds' else 1}")
    return out
