"""The host side of the module's on-board model and localization (SPEC.md §9.1, §9.2).

* `build_image(model)`: compress a calibrated `SensorModel` into the module's table format
  (`protocol.onboard.ModelImage`): expected brightness over detector offsets on a 41 x 41 grid at 2.5°
  (±50°), one byte per node in units of ``scale`` counts (the brightest node maps to 255 or less), the
  far-field level, and the noise model (one sample's variance and the model error's variance at 17 knots),
  and the position blur (a 4.2° cell's spread plus the servo's pose sigma).
* `upload(module, image)`: MODEL_BEGIN, 48-byte MODEL_CHUNKs (each written to EEPROM before its ACK:
  ~0.4 s), MODEL_COMMIT; `info(module)`: MODEL_INFO as a dict.
* `locate_onboard(module, ...)`: LOCATE, the LOCATE_STEPs as they come, and the LOCATE_RESULT, in the
  result format of ``seres-hil locate``; with a model, two checks of the module's answer: ``exact`` (the
  module's readings replayed through `protocol.onboard`, the module's own fixed-point algorithm, with the
  image built from the model: the peak cell must be the module's) and ``host`` (the same readings through
  the host's sequential localizer, `seres_hil.localize.sequential`: the distance between the peaks).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from protocol import messages as m
from protocol import onboard as ob

from .link_types import DeviceError

__all__ = ["build_image", "upload", "info", "locate_onboard", "replay_exact", "replay_host", "CHUNK"]

CHUNK = 48  # bytes per MODEL_CHUNK: ~0.41 s of EEPROM writing, well inside the module's watchdog
STEP_DEG = 2.5
HALF_DEG = 50.0
CELL_DEG = 4.2
STEP_TIMEOUT_S = 15.0  # between two LOCATE frames: the policy (<= 1.5 s), the move, the samples, the update


def build_image(model: Any, step_deg: float = STEP_DEG, half_deg: float = HALF_DEG) -> ob.ModelImage:
    """The module's image of a `SensorModel` (see the module docstring). Deterministic for a model file."""
    from .localize.reading import far_field_counts, pose_sigma_of

    if hasattr(model, "shapes"):
        raise ValueError("the module holds one model: pass a single-distance calibration file, not a model set")
    n = int(round(2 * half_deg / step_deg)) + 1
    ax = -half_deg + step_deg * np.arange(n)
    dy, dp = np.meshgrid(ax, ax, indexing="ij")
    b = np.asarray(model.brightness(dy, dp), float)
    far = float(far_field_counts(model))
    scale_q8 = max(1, math.ceil(float(b.max()) * 256 / 255))
    tab = np.clip(np.rint(b * 256 / scale_q8), 0, 255).astype(np.uint8)
    e_shift = 0
    while max(float(b.max()), far) * 16 / 2**e_shift > 16:
        e_shift += 1
    knots = np.arange(ob.N_KNOTS) * 2**e_shift / 16.0
    vn = np.rint(16 * np.asarray(model.sigma(knots), float) ** 2)
    vm = np.rint(16 * np.asarray(model.model_error_sd(knots), float) ** 2)
    w = CELL_DEG**2 / 12 + pose_sigma_of(model) ** 2  # deg² of position spread
    blur = int(round(w * (scale_q8 / 256 / step_deg) ** 2 * 65536))  # var_q4 = g2 * blur >> 16 (g = 2 steps' sum)

    def u16(v: np.ndarray) -> tuple[int, ...]:
        return tuple(int(x) for x in np.clip(v, 0, 65535))

    return ob.ModelImage(
        n,
        n,
        int(round(-half_deg * 256)),
        int(round(-half_deg * 256)),
        int(round(step_deg * 256)),
        scale_q8,
        min(int(round(far * 16)), 16368),
        e_shift,
        min(blur, 65535),
        u16(vn),
        u16(vm),
        tab,
    )


def upload(module: Any, image: ob.ModelImage, on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Write an image into the module (MODEL_BEGIN, chunks, MODEL_COMMIT). Returns timing and MODEL_INFO."""
    data = image.to_bytes()
    tag = int.from_bytes(os.urandom(2), "little")
    t0 = time.monotonic()
    module.request(m.ModelBegin(tag, len(data), ob.crc32(data), ob.FORMAT), extra_s=0.05, reply=(m.Ack,))
    for off in range(0, len(data), CHUNK):
        part = data[off : off + CHUNK]
        module.request(m.ModelChunk(tag, off, tuple(part)), extra_s=0.01 * len(part) + 0.1, reply=(m.Ack,))
        if on_progress is not None:
            on_progress(off + len(part), len(data))
    module.request(m.ModelCommit(tag), extra_s=0.5, reply=(m.Ack,))
    out = info(module)
    out["upload_s"] = round(time.monotonic() - t0, 3)
    return out


def info(module: Any) -> dict:
    """MODEL_INFO: present, format, size (bytes), crc32 (hex text), generation."""
    r = module.request(m.ModelInfoRequest(), reply=(m.ModelInfo,))
    return {
        "present": bool(r.present),
        "format": r.format,
        "size": r.size,
        "crc32": f"0x{r.crc32:08X}",
        "generation": r.generation,
    }


def image_info(image: ob.ModelImage) -> dict:
    """What MODEL_INFO would say of an image (the host's side of the comparison)."""
    return {"format": ob.FORMAT, "size": image.size, "crc32": f"0x{image.crc:08X}"}


# --- LOCATE ----------------------------------------------------------------------------------------------
def locate_onboard(
    module: Any,
    *,
    samples: int = 8,
    max_readings: int = 12,
    threshold: float = 0.9,
    model: Any = None,
    on_step: Callable[[dict], None] | None = None,
) -> dict:
    """Run LOCATE on the module and return the result (the format of ``seres-hil locate``) with ``steps``
    and, given ``model``, ``checks`` (see the module docstring)."""
    if not 1 <= samples <= 64:
        raise ValueError(f"samples {samples} is outside 1..64")
    if not 1 <= max_readings <= 40:
        raise ValueError(f"max readings {max_readings} is outside 1..40")
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold {threshold} is outside (0, 1]")
    req = m.Locate(max_readings, samples, min(int(round(threshold * 65536)), 65535))
    steps: list[dict] = []
    final: m.LocateResult | None = None
    with module._lock:
        seq = module._next_seq()
        module._send(req, seq)
        deadline = time.monotonic() + STEP_TIMEOUT_S + module.timeout
        while final is None:
            fr = module._poll(deadline)
            if fr is None:
                if time.monotonic() >= deadline:
                    raise DeviceError(
                        f"{module.port}: LOCATE stalled (no frame for {STEP_TIMEOUT_S:g} s)", m.ErrorCode.INTERNAL, 0
                    )
                continue
            if fr.seq != seq:
                continue
            msg = fr.msg
            if isinstance(msg, m.Error):
                raise module._device_error(msg, "Locate")
            if isinstance(msg, m.LocateStep):
                rec = step_record(msg, samples)
                steps.append(rec)
                if on_step is not None:
                    on_step(rec)
                deadline = time.monotonic() + STEP_TIMEOUT_S + module.timeout
            elif isinstance(msg, m.LocateResult):
                final = msg
    res = result_of(final, steps)
    if model is not None:
        res["checks"] = checks(model, final, steps, samples)
    res["steps"] = steps
    return res


def step_record(msg: m.LocateStep, samples: int) -> dict:
    """One LOCATE_STEP in host units."""
    return {
        "record": "step",
        "reading": msg.reading,
        "candidate": msg.candidate,
        "cmd": [float(v) / 100 for v in ob.CANDIDATES_CDEG[msg.candidate]],
        "pose": [msg.yaw_cdeg / 100, msg.pitch_cdeg / 100],
        "pose_cdeg": [msg.yaw_cdeg, msg.pitch_cdeg],
        "sum": msg.sum,
        "samples": samples,
        "counts": msg.sum / samples,
        "peak_cell": [msg.peak_i, msg.peak_j],
        "p_peak": round(msg.peak_q16 / 65536, 6),
        "p_none": round(msg.none_q16 / 65536, 6),
        "expected_gain_nats": msg.gain_mnats / 1000,
        "policy_ms": round(msg.policy_cycles / 4000, 2),
        "update_ms": round(msg.update_cycles / 4000, 2),
    }


def result_of(r: m.LocateResult, steps: list[dict]) -> dict:
    status = m.LOCATE_STATUS.get(r.status, f"status {r.status}")
    found = status not in ("not-found", "aborted")
    return {
        "status": status,
        "onboard": True,
        "peak_cell": [r.peak_i, r.peak_j] if found else None,
        "estimate_deg": [(r.peak_i - 12) * CELL_DEG, (r.peak_j - 12) * CELL_DEG] if found else None,
        "p_peak": round(r.peak_q16 / 65536, 6) if found else None,
        "p_none": round(r.none_q16 / 65536, 6),
        "readings_used": r.readings,
        "credible90": None,
        "model_crc32": f"0x{r.model_crc32:08X}",
    }


def replay_exact(image: ob.ModelImage, steps: list[dict], samples: int) -> np.ndarray:
    """The module's belief after its readings, by the module's own algorithm (`protocol.onboard`)."""
    vt = ob.vt_table(image, samples)
    bel = ob.new_belief()
    for s in steps:
        bel = ob.update(image, vt, bel, s["pose_cdeg"][0], s["pose_cdeg"][1], ob.b16_of(s["sum"], samples))
    return bel


def replay_host(model: Any, steps: list[dict], samples: int) -> dict:
    """The host's sequential localizer (1.4° cells, Student-t reading model) over the same readings."""
    from .localize.active import fine_grid
    from .localize.sequential import Belief, summarize

    g = fine_grid()
    b = Belief(g)
    for s in steps:
        b.update(model, np.array(s["pose"], float), np.array(s["counts"], float), samples)
    return summarize(b.cells, float(b.p_none), g)


def _region(flat_cells: np.ndarray) -> dict:
    """The 90 % region of the module's belief (flat row-major indices of its 24 x 24 cells) in the host
    ``locate`` format: cells, area (deg²), parts (8-connected) and the outline polygon ([yaw, pitch] deg)."""
    from scipy import ndimage

    from .grid import Grid
    from .localize.sequential import region_polygon

    flat = np.zeros(ob.N * ob.N, bool)
    flat[flat_cells] = True
    mask = flat.reshape(ob.N, ob.N)
    return {
        "area_deg2": round(len(flat_cells) * CELL_DEG**2, 3),
        "polygon": region_polygon(mask, Grid()),
        "parts": int(ndimage.label(mask, structure=np.ones((3, 3), bool))[1]),
        "cells": len(flat_cells),
    }


def checks(model: Any, r: m.LocateResult, steps: list[dict], samples: int) -> dict:
    """Both checks of a module's LOCATE against the model file (see the module docstring)."""
    img = build_image(model)
    same_model = img.crc == r.model_crc32
    bel = replay_exact(img, steps, samples)
    pi, pj, pq, nq = ob.summary(bel)
    exact = {
        "same_model": same_model,
        "peak_cell": [pi, pj],
        "p_peak_q16": pq,
        "match": same_model and [pi, pj] == [r.peak_i, r.peak_j] and pq == r.peak_q16,
    }
    cells = bel[:-1].astype(float) / bel.sum()
    order = np.argsort(-cells, kind="stable")
    n90 = int(np.searchsorted(np.cumsum(cells[order]), 0.9 * cells.sum())) + 1
    region = _region(order[:n90])
    host = replay_host(model, steps, samples)
    dist = None
    if host["peak_cell"] is not None and r.status in (0, 2):
        dist = max(abs(host["peak_cell"][0] - r.peak_i), abs(host["peak_cell"][1] - r.peak_j))
    agree_status = (host["status"] == "not-found") == (r.status == 1)
    return {
        "exact": exact,
        "credible90_cells": n90,
        "credible90": region,
        "host": {
            "status": host["status"],
            "peak_cell": host["peak_cell"],
            "estimate_deg": host["estimate_deg"],
            "p_peak": host["p_peak"],
            "distance_cells": dist,
        },
        "host_agrees": bool(exact["match"] and agree_status and (dist is None or dist <= 1)),
    }


def run_onboard_cli(a: Any) -> int:
    """``seres-hil locate --onboard`` once the arguments are parsed: LOCATE, then the checks with ``--model``.

    Prints the result in the format of ``seres-hil locate`` (``--json``: one object) with ``checks``
    (``exact``, ``host``, ``host_agrees``). Exit 1 when the host disagrees or ``--truth`` FAILs."""
    import json
    import sys

    from calibration import load_model

    from .argtypes import baud_of
    from .link import Module
    from .locate import score_against_truth

    if not a.port:
        raise ValueError("no port given: pass --port PATH|URL or set SERES_PORT")
    if not 1 <= a.samples <= 64:
        raise ValueError(f"--samples {a.samples} is outside 1..64 with --onboard")
    if a.max_readings is None:
        a.max_readings = 12
    if not 1 <= a.max_readings <= 40:
        raise ValueError(f"--max-readings {a.max_readings} is outside 1..40 with --onboard")
    if getattr(a, "max_beacons", 1) != 1:
        raise ValueError("--max-beacons 2 is a host localizer option: the module localizes one beacon")
    model = load_model(a.model) if a.model else None
    say = (lambda _t: None) if a.json else (lambda t: print(t, file=sys.stderr, flush=True))

    def on_step(rec: dict) -> None:
        say(
            f"reading {rec['reading']}: pose ({rec['pose'][0]:+6.1f}°, {rec['pose'][1]:+6.1f}°) mean "
            f"{rec['counts']:7.2f} counts -> peak cell {tuple(rec['peak_cell'])} P {rec['p_peak']:.3f}, "
            f"P(none) {rec['p_none']:.3f} (policy {rec['policy_ms']:.0f} ms, update {rec['update_ms']:.0f} ms on board)"
        )

    with Module(a.port, baudrate=baud_of(a)) as mod:
        if 0x19 not in mod.capabilities():
            raise ValueError(f"{a.port}: the module cannot localize on board (CAPABILITIES lacks LOCATE 0x19)")
        res = locate_onboard(mod, samples=a.samples, max_readings=a.max_readings, model=model, on_step=on_step)
    steps = res.pop("steps")
    res["readings"] = [{"pose": s["pose"], "sum": s["sum"], "samples": s["samples"]} for s in steps]
    res.update(score_against_truth(res, a.truth))
    ck = res.get("checks")
    if ck is not None:  # the module reports its peak only: the region is the replay of its own algorithm
        res["credible90"] = ck["credible90"]
    if a.json:
        print(json.dumps(res))
    else:
        head = (
            f"{res['status']} on board: peak cell {tuple(res['peak_cell'])} (P = {res['p_peak']:.2f}), "
            f"{res['readings_used']} readings"
            if res["peak_cell"]
            else f"{res['status']} on board after {res['readings_used']} readings (P(none) = {res['p_none']:.3f})"
        )
        if ck is not None:
            ex, h = ck["exact"], ck["host"]
            head += (
                f"\nexact replay (module's algorithm): peak {tuple(ex['peak_cell'])} -> "
                f"{'MATCH' if ex['match'] else 'MISMATCH' + ('' if ex['same_model'] else ' (another model is on the module)')}"
                f"\nhost localizer: {h['status']}, peak {h['peak_cell'] and tuple(h['peak_cell'])}, "
                f"{h['distance_cells']} cell(s) from the module's -> host {'agrees' if ck['host_agrees'] else 'DISAGREES'}"
            )
        if res.get("verdict"):
            head += f"\ntruth ({a.truth[0]:g}, {a.truth[1]:g}): {res['error_cells']} cell(s) off -> {res['verdict']}"
        print(head)
    bad = (ck is not None and not ck["host_agrees"]) or res.get("verdict") == "FAIL"
    return 1 if bad else 0
