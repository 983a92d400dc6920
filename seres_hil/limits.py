"""Measurement limits: one TOML table per measurement, judged PASS, MARGINAL or FAIL.

The defaults ship with the package (``seres_hil/limits_default.toml``; ``seres-hil procedure limits``
prints them). A file given with ``--limits`` overrides only what it names: a table replaces the keys it
sets, and setting ``min`` (``max``) without ``marginal_min`` (``marginal_max``) drops that side's marginal
band. Judgement of a value ``v``::

    v < min or v > max                        FAIL
    v < marginal_min or v > marginal_max      MARGINAL (only inside min..max)
    otherwise                                 PASS

A value that could not be measured (None, NaN) is FAIL. An *informational* measurement (recorded, not
judged against its limits, e.g. the 1D model's oblique leftover when the raster model absorbs it) is
``INFO`` and does not count toward the run's outcome. The run is FAIL if any measurement FAILs, else
MARGINAL if any is MARGINAL, else PASS.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

PASS, MARGINAL, FAIL, INFO = "PASS", "MARGINAL", "FAIL", "INFO"
_RANK = {INFO: -1, PASS: 0, MARGINAL: 1, FAIL: 2}
_BOUND_KEYS = ("min", "max", "marginal_min", "marginal_max")
_TEXT_KEYS = ("unit", "description")
SPECIAL_TABLES = ("verification",)
WORKSPACE_DEG = 50.0


class LimitsError(ValueError):
    """A limits file is unreadable or malformed; the message names the file and the table."""


@dataclass(frozen=True)
class Limit:
    """The limits of one measurement (``unit`` is the measurement's unit; bounds in that unit)."""

    name: str
    unit: str
    min: float | None = None
    max: float | None = None
    marginal_min: float | None = None
    marginal_max: float | None = None
    description: str = ""

    def judge(self, value: float | None) -> str:
        """PASS, MARGINAL or FAIL for ``value`` (None or NaN: FAIL)."""
        if value is None or not math.isfinite(float(value)):
            return FAIL
        v = float(value)
        if (self.min is not None and v < self.min) or (self.max is not None and v > self.max):
            return FAIL
        if (self.marginal_min is not None and v < self.marginal_min) or (
            self.marginal_max is not None and v > self.marginal_max
        ):
            return MARGINAL
        return PASS

    def bounds(self) -> dict[str, float]:
        """The bounds that are set, as a JSON-ready dict."""
        return {k: getattr(self, k) for k in _BOUND_KEYS if getattr(self, k) is not None}

    def text(self) -> str:
        """``0 ≤ x ≤ 2 (PASS ≤ 1)``-style one-line summary."""
        lo, hi = self.min, self.max
        core = (
            f"{lo:g} ≤ x ≤ {hi:g}"
            if lo is not None and hi is not None
            else f"x ≥ {lo:g}"
            if lo is not None
            else f"x ≤ {hi:g}"
            if hi is not None
            else "no limit"
        )
        band = [
            f"≥ {self.marginal_min:g}" if self.marginal_min is not None else "",
            f"≤ {self.marginal_max:g}" if self.marginal_max is not None else "",
        ]
        band = [b for b in band if b]
        return core + (f" (PASS {' and '.join(band)})" if band else "")


@dataclass
class Measurement:
    """One named value with its limits and outcome. ``limit`` names the limits table it was judged by."""

    name: str
    unit: str
    value: float | None
    outcome: str
    limits: dict[str, float]
    limit: str
    phase: str = ""
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        v = self.value
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        d = {
            "name": self.name,
            "unit": self.unit,
            "value": v,
            "outcome": self.outcome,
            "limits": self.limits,
            "limit": self.limit,
            "phase": self.phase,
        }
        if self.note:
            d["note"] = self.note
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Measurement:
        return cls(
            d["name"],
            d.get("unit", ""),
            d.get("value"),
            d["outcome"],
            dict(d.get("limits") or {}),
            d.get("limit", d["name"]),
            d.get("phase", ""),
            d.get("note", ""),
        )


@dataclass
class Limits:
    """Every measurement's limits and the verification positions (degrees)."""

    table: dict[str, Limit]
    positions: list[tuple[float, float]] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)  # default file, then the override file if any

    def __getitem__(self, name: str) -> Limit:
        try:
            return self.table[name]
        except KeyError:
            raise KeyError(f"no limits for measurement {name!r}") from None

    def measure(
        self,
        name: str,
        value: float | None,
        *,
        limit: str | None = None,
        phase: str = "",
        note: str = "",
        informational: bool = False,
    ) -> Measurement:
        """A :class:`Measurement` of ``value`` judged by the table ``limit`` (default: ``name``)."""
        lim = self[limit or name]
        if value is not None:
            value = float(value)
        outcome = INFO if informational else lim.judge(value)
        return Measurement(name, lim.unit, value, outcome, lim.bounds(), lim.name, phase, note)

    def trial_verdict(self, error_cells: int | None, error_deg: float | None = None) -> str:
        """A localization trial's verdict: the worse of ``verification_error_cells`` and (when given)
        ``verification_error_deg``. No estimate (None) is FAIL. Used by ``trial`` and the procedure."""
        out = self["verification_error_cells"].judge(error_cells)
        if error_deg is not None:
            out = worst([out, self["verification_error_deg"].judge(error_deg)])
        return out

    def to_toml(self) -> str:
        """These limits as a TOML file that :func:`load_limits` reads back to the same limits."""
        lines = [
            "# seres-hil procedure limits (`seres-hil procedure limits`); see docs/PROCEDURE.md",
            "# FAIL outside min..max; MARGINAL outside marginal_min..marginal_max; else PASS.",
            "",
            "[verification]",
            f"positions = [{', '.join(f'[{y:g}, {p:g}]' for y, p in self.positions)}]",
        ]
        for name, lim in self.table.items():
            lines += ["", f"[{name}]", f"unit = {_toml_str(lim.unit)}"]
            if lim.description:
                lines.append(f"description = {_toml_str(lim.description)}")
            lines += [f"{k} = {v!r}" for k, v in lim.bounds().items()]
        return "\n".join(lines) + "\n"


def worst(outcomes: Iterable[str]) -> str:
    """The run's outcome from its measurements' outcomes (INFO does not count; none at all is PASS)."""
    out = PASS
    for o in outcomes:
        if _RANK.get(o, 2) > _RANK[out]:
            out = o if o in _RANK else FAIL
    return out


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def default_path() -> Path:
    """The shipped defaults file."""
    return Path(str(resources.files("seres_hil") / "limits_default.toml"))


def _parse(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise LimitsError(f"{where}: not valid TOML ({e})") from None


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise LimitsError(f"{where}: must be a finite number, got {v!r}")
    return float(v)


def _positions(v: Any, where: str) -> list[tuple[float, float]]:
    if not isinstance(v, list) or not v:
        raise LimitsError(f"{where}: positions must be a non-empty list of [yaw, pitch] pairs in degrees")
    out = []
    for i, pos in enumerate(v):
        if not isinstance(pos, list) or len(pos) != 2:
            raise LimitsError(f"{where}: positions[{i}] = {pos!r} is not a [yaw, pitch] pair")
        y, p = (_number(x, f"{where}: positions[{i}]") for x in pos)
        if abs(y) > WORKSPACE_DEG or abs(p) > WORKSPACE_DEG:
            raise LimitsError(f"{where}: positions[{i}] = {pos!r} is outside the ±{WORKSPACE_DEG:g}° workspace")
        out.append((y, p))
    return out


def _merge(base: Limit | None, name: str, t: Any, where: str) -> Limit:
    w = f"{where}: [{name}]"
    if not isinstance(t, dict):
        raise LimitsError(f"{w}: must be a table")
    unknown = sorted(set(t) - set(_BOUND_KEYS) - set(_TEXT_KEYS))
    if unknown:
        raise LimitsError(f"{w}: unknown key {unknown[0]!r}; use {', '.join(_BOUND_KEYS + _TEXT_KEYS)}")
    kw: dict[str, Any] = {k: getattr(base, k) for k in _BOUND_KEYS} if base else dict.fromkeys(_BOUND_KEYS)
    for side in ("min", "max"):
        if side in t and f"marginal_{side}" not in t:
            kw[f"marginal_{side}"] = None
    for k in _BOUND_KEYS:
        if k in t:
            kw[k] = _number(t[k], f"{w} {k}")
    unit = t.get("unit", base.unit if base else None)
    if unit is None:
        raise LimitsError(f"{w}: a new measurement needs a unit")
    if base is not None and unit != base.unit:
        raise LimitsError(f"{w}: unit {unit!r} differs from the measurement's unit {base.unit!r}")
    lo, hi, mlo, mhi = kw["min"], kw["max"], kw["marginal_min"], kw["marginal_max"]
    if lo is not None and hi is not None and lo > hi:
        raise LimitsError(f"{w}: min {lo:g} is above max {hi:g}")
    for k, v in (("marginal_min", mlo), ("marginal_max", mhi)):
        if v is not None and ((lo is not None and v < lo) or (hi is not None and v > hi)):
            raise LimitsError(f"{w}: {k} {v:g} lies outside min..max")
    if mlo is not None and mhi is not None and mlo > mhi:
        raise LimitsError(f"{w}: marginal_min {mlo:g} is above marginal_max {mhi:g}")
    desc = str(t.get("description", base.description if base else ""))
    return Limit(name, str(unit), lo, hi, mlo, mhi, desc)


def _apply(lim: Limits, doc: dict[str, Any], where: str, known_only: bool) -> None:
    for name, t in doc.items():
        if name == "verification":
            if not isinstance(t, dict) or set(t) - {"positions"}:
                raise LimitsError(f"{where}: [verification] takes only positions = [[yaw, pitch], ...]")
            if "positions" in t:
                lim.positions = _positions(t["positions"], f"{where}: [verification]")
            continue
        if known_only and name not in lim.table:
            raise LimitsError(f"{where}: [{name}] is not a measurement; known: {', '.join(lim.table)}")
        lim.table[name] = _merge(lim.table.get(name), name, t, where)


def load_limits(path: str | Path | None = None) -> Limits:
    """The default limits, overridden by the file at ``path`` when given. :class:`LimitsError` names the
    file and table at fault."""
    dp = default_path()
    lim = Limits({}, [], [str(dp)])
    _apply(lim, _parse(dp.read_text(encoding="utf-8"), str(dp)), str(dp), known_only=False)
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as e:
            raise LimitsError(f"{p}: cannot read limits file: {e.strerror or e}") from None
        except UnicodeDecodeError:
            raise LimitsError(f"{p}: not a limits file: not UTF-8 text") from None
        _apply(lim, _parse(text, str(p)), str(p), known_only=True)
        lim.sources.append(str(p))
    return lim


def loads_limits(text: str, where: str) -> Limits:
    """The default limits overridden by the TOML ``text`` (e.g. a record's copy); ``where`` names it in errors."""
    lim = load_limits()
    _apply(lim, _parse(text, where), where, known_only=True)
    lim.sources.append(where)
    return lim


__all__ = [
    "FAIL",
    "INFO",
    "MARGINAL",
    "PASS",
    "Limit",
    "Limits",
    "LimitsError",
    "Measurement",
    "default_path",
    "load_limits",
    "loads_limits",
    "worst",
]
