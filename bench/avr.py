"""Benchmarks of the reference firmware on the simulated ATmega128 (simavr, 4 MHz): ``python bench/avr.py``.

Cycle counts are simulated CPU cycles, so the milliseconds are what a real ATmega128L at 4 MHz takes. The
on-board EIM and Bayes times come from the firmware's own cycle stamp (Timer3) and are cross-checked with
the harness's measurement of the compute marker pin (PC7). The PING round trip runs at real-time pacing
over the 38400-baud UART (wire time included) through the pty.

``--json`` prints one JSON object; otherwise a table. Targets: EIM <= 50 ms, Bayes update <= 100 ms; the
paper's Newton-Raphson EIM took 10-30 s on the same 4 MHz MCU.

On-board localization (``--beacons N``, default 100; 0 skips it): a model calibrated on the simulated bench
module (raster included) is uploaded at real-time pacing with the EEPROM write time modelled
(``model_upload_s``, 38400 baud, commit included), then LOCATE runs on N beacons uniform over ±50° (at most
12 readings, 8 samples) on the unthrottled simulator with the ``bench`` physics at the ADC. Keys:
``onboard_policy_step_ms`` (the longest choice of the next pose, firmware cycles / 4 MHz; ``..._median``),
``onboard_update_ms`` (mean Bayes update from the EEPROM table; ``..._max``), ``onboard_locate_p90_cells``
(Chebyshev, peak cell to the truth's), ``onboard_host_agreement`` (the module's peak = the host's replay of
the module's algorithm), ``onboard_vs_host_p90_cells`` (against the host's full localizer on the same
readings), ``locate_stack_free_bytes`` (SRAM left below the deepest stack of the run), and, for the policy's
cost in accuracy, ``host_policy_p90_cells`` / ``reference_policy_p90_cells``: the host's information-gain
policy and the module's algorithm (host reference, bit-exact) on the same simulated beacons (no simulator).
Targets: policy <= 1500 ms, update <= 100 ms, p90 <= 1 cell, agreement >= 0.99, vs host <= 1 cell,
upload <= 20 s, stack free >= 64 bytes.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from protocol import messages as m  # noqa: E402
from seres_hil import sim as S  # noqa: E402

EIM_TARGET_MS = 50.0
BAYES_TARGET_MS = 100.0
PAPER_EIM_S = (10.0, 30.0)
TRIANGLE = [(-29.4, 0.0), (8.4, -25.2), (8.4, 8.4)]  # the paper's EIM cells (5,12), (14,6), (14,14)


def _ellipse_through(src, pose, ratio):
    dy, dp = src[0] - pose[0], src[1] - pose[1]
    b = math.sqrt((dy / ratio) ** 2 + dp**2)
    return ratio * b, b


def eim_cases(n: int, rng: np.random.Generator, generic: bool) -> list[S.Eim]:
    """EIM requests whose ellipses all pass through a random source. Model-consistent cases share the
    sensor model's aspect ratio (45/36: the resultant degenerates to a quadratic); generic ones do not."""
    out = []
    for _ in range(n):
        src = tuple(rng.uniform(-30, 30, 2))
        ratios = rng.uniform(1.0, 1.5, 3) if generic else [1.25] * 3
        out.append(S.Eim.from_readings([(h, k, *_ellipse_through(src, (h, k), r)) for (h, k), r in zip(TRIANGLE, ratios)]))
    return out


def run(n_eim: int = 20, n_ping: int = 30) -> dict:
    S.build()
    size = S.firmware_size()
    rng = np.random.default_rng(2024)
    out: dict = {}
    # compute: unthrottled simulation (cycle counts do not depend on pacing)
    with S.Simulator(preset="bench", source=(16.8, 16.8), seed=5, speed=0.0, do_build=False) as sim:
        with S.RawClient(sim.port, timeout=10.0) as c:
            c.receive(3.0)
            stats = {}
            for kind, generic in (("model", False), ("generic", True)):
                cyc = []
                for req in eim_cases(n_eim, rng, generic):
                    r = c.request(req).msg
                    assert isinstance(r, S.EimResult), r
                    cyc.append(r.cycles)
                stats[kind] = cyc
            # Bayes: the paper's four readings on the bench preset
            ph = sim.physics
            model = S.BayesModel.from_response(
                lambda r2: ph.ambient_counts + 1023 * ph.fraction(ph.width_yaw_deg * np.sqrt(r2), 0.0),
                ph.width_yaw_deg, ph.width_pitch_deg, 4.0, ph.noise_shot)
            c.request(model)
            c.request(S.BayesReset())
            bay = []
            for cell in ((12, 12), (5, 12), (14, 6), (14, 14)):
                pose = ((cell[0] - 12) * 4.2, (cell[1] - 12) * 4.2)
                counts = int(round(float(ph.expected_counts_at(*pose))))
                r = c.request(S.BayesUpdate(round(pose[0] * 100), round(pose[1] * 100), counts)).msg
                assert isinstance(r, S.BayesResult), r
                bay.append(r.cycles)
            peak = (r.peak_i, r.peak_j)
        time.sleep(0.1)
        spans = sim.marker_spans()
    stack_peak = sim.stack_peak_bytes
    fw_total = sum(stats["model"]) + sum(stats["generic"]) + sum(bay)
    # real-time pacing for the link
    with S.Simulator(preset="bench", seed=6, speed=1.0, do_build=False) as sim:
        with S.RawClient(sim.port, timeout=2.0) as c:
            c.receive(3.0)
            rtts = []
            for i in range(n_ping):
                t = time.perf_counter()
                c.request(m.Ping(i))
                rtts.append((time.perf_counter() - t) * 1000.0)
    eim_model = statistics.median(stats["model"])
    eim_generic = statistics.median(stats["generic"])
    bayes = statistics.mean(bay)
    out.update(
        eim_cycles=int(eim_model),
        eim_ms_at_4mhz=round(eim_model / 4000, 2),
        eim_max_ms_at_4mhz=round(max(stats["model"]) / 4000, 2),
        eim_generic_cycles=int(eim_generic),
        eim_generic_ms_at_4mhz=round(eim_generic / 4000, 2),
        eim_generic_max_ms_at_4mhz=round(max(stats["generic"]) / 4000, 2),
        eim_target_ms=EIM_TARGET_MS,
        eim_ratio_to_target=round(eim_model / 4000 / EIM_TARGET_MS, 3),
        bayes_update_cycles=int(bayes),
        bayes_update_ms_at_4mhz=round(bayes / 4000, 2),
        bayes_update_max_ms_at_4mhz=round(max(bay) / 4000, 2),
        bayes_target_ms=BAYES_TARGET_MS,
        bayes_ratio_to_target=round(bayes / 4000 / BAYES_TARGET_MS, 3),
        bayes_peak_cell=list(peak),
        marker_cycles_total=int(sum(spans)),
        firmware_cycles_total=int(fw_total),
        sram_bytes=size["sram_bytes"],
        stack_margin_bytes=size["stack_margin_bytes"],
        stack_peak_bytes=stack_peak,
        stack_free_at_peak_bytes=None if stack_peak is None else size["stack_margin_bytes"] - stack_peak,
        flash_bytes=size["flash_bytes"],
        ping_rtt_ms=round(statistics.median(rtts), 2),
        ping_rtt_p90_ms=round(sorted(rtts)[int(0.9 * (len(rtts) - 1))], 2),
        ping_wire_ms=round((12 + 16) * 11 / 38461 * 1000, 2),
        baud=38400,
        paper_eim_s=list(PAPER_EIM_S),
        eim_speedup_vs_paper=round(PAPER_EIM_S[0] * 1000 / (eim_model / 4000)),
        f_cpu_hz=S.F_CPU,
    )
    return out


ONBOARD_TARGETS = {"onboard_policy_step_ms": ("<=", 1500), "onboard_update_ms": ("<=", 100),
                   "onboard_locate_p90_cells": ("<=", 1), "onboard_host_agreement": (">=", 0.99),
                   "onboard_vs_host_p90_cells": ("<=", 1), "model_upload_s": ("<=", 20),
                   "locate_stack_free_bytes": (">=", 64)}


def _p90(v: list) -> float:
    return float(np.percentile(np.asarray(v, float), 90)) if v else float("nan")


def run_onboard(beacons: int, seed: int = 18) -> dict:
    """The on-board keys (see the module docstring)."""
    import tempfile

    from calibration import load_model
    from mock_device.physics import from_preset
    from seres_hil.evaluate import calibrate_on_mock
    from seres_hil.grid import Grid
    from seres_hil.link import Module
    from seres_hil.onboard import build_image, locate_onboard, upload

    with tempfile.TemporaryDirectory() as d:
        mpath = Path(d) / "model.json"
        calibrate_on_mock("bench", None, 1001, True).save(mpath)
        model = load_model(mpath)
        image = build_image(model)
        ee = Path(d) / "ee.bin"
        with S.Simulator(preset="bench", seed=seed, speed=1.0, eeprom=ee, do_build=False) as sim:
            with Module(sim.port, baudrate=38400) as mod:
                up = upload(mod, image)
        rng = np.random.default_rng(seed)
        srcs = rng.uniform(-50, 50, (beacons, 2))
        grid = Grid()
        errs, agree, vs_host, pol, upd = [], [], [], [], []
        with S.Simulator(preset="bench", seed=seed + 1, speed=0.0, eeprom=ee, do_build=False) as sim:
            with Module(sim.port, baudrate=38400) as mod:
                for src in srcs:
                    sim.server.physics = from_preset("bench", source=(float(src[0]), float(src[1])))
                    sim.server._cache.clear()
                    res = locate_onboard(mod, model=model)
                    tc = grid.deg_to_cell(*src)
                    pk = res["peak_cell"] or [-99, -99]
                    errs.append(max(abs(pk[0] - tc[0]), abs(pk[1] - tc[1])))
                    agree.append(bool(res["checks"]["exact"]["match"]))
                    dist = res["checks"]["host"]["distance_cells"]
                    vs_host.append(99 if dist is None else dist)
                    pol += [s["policy_ms"] for s in res["steps"]]
                    upd += [s["update_ms"] for s in res["steps"]]
            time.sleep(0.1)
        size = S.firmware_size()
        peak = sim.stack_peak_bytes
        ref = reference_policies(model, srcs, seed)
    return {"onboard_beacons": beacons, "model_upload_s": up["upload_s"], "model_image_bytes": image.size,
            "onboard_policy_step_ms": round(max(pol), 1), "onboard_policy_step_median_ms": round(statistics.median(pol), 1),
            "onboard_update_ms": round(statistics.mean(upd), 1), "onboard_update_max_ms": round(max(upd), 1),
            "onboard_locate_p90_cells": _p90(errs), "onboard_locate_max_cells": int(max(errs)),
            "onboard_host_agreement": round(float(np.mean(agree)), 4), "onboard_vs_host_p90_cells": _p90(vs_host),
            "locate_stack_free_bytes": None if peak is None else size["stack_margin_bytes"] - peak, **ref}


def reference_policies(model, srcs: np.ndarray, seed: int) -> dict:
    """The policy's cost in accuracy: the module's algorithm (host reference) and the host's information-gain
    policy on the same simulated beacons, <= 12 readings of 8 samples, bench physics and servo errors."""
    from mock_device.physics import ADC_MAX, detector_frame_offsets, from_preset
    from protocol import onboard as ob
    from seres_hil.evaluate import servo_error_deg
    from seres_hil.evaluate_adaptive import run_adaptive_trials
    from seres_hil.grid import Grid
    from seres_hil.onboard import build_image

    physics = from_preset("bench")
    slop, quant = servo_error_deg("bench")
    rng = np.random.default_rng(seed + 2)
    grid = Grid()
    tc = np.array([grid.deg_to_cell(*s) for s in srcs])
    host = run_adaptive_trials(model, physics, srcs, len(srcs), 8, rng, slop, quant, max_readings=12)
    host_err = np.abs(host["cell"] - tc).max(axis=1)
    image = build_image(model)
    vt = ob.vt_table(image, 8)
    errs, used = [], []
    for s, t in zip(srcs, tc):
        bel = ob.new_belief()
        for r in range(12):
            c, _ = ob.choose(image, vt, bel)
            cmd = ob.CANDIDATES_CDEG[c] / 100.0
            true = cmd + slop * rng.standard_normal(2)
            rep = np.round(cmd / quant) * quant
            dy, dp = detector_frame_offsets(true[0], true[1], s[0], s[1])
            mean = physics.ambient_counts + ADC_MAX * physics.fraction(dy, dp)
            x = np.clip(np.rint(mean + physics.noise_sigma(mean - physics.ambient_counts) * rng.standard_normal(8)), 0, ADC_MAX)
            bel = ob.update(image, vt, bel, int(round(rep[0] * 100)), int(round(rep[1] * 100)), ob.b16_of(int(x.sum()), 8))
            pi, pj, pq, nq = ob.summary(bel)
            if pq >= 58982 or nq >= ob.NONE_STOP_Q16:
                break
        errs.append(max(abs(pi - t[0]), abs(pj - t[1])))
        used.append(r + 1)
    return {"host_policy_p90_cells": _p90(list(host_err)), "host_policy_readings_mean": round(float(np.mean(host["readings"])), 2),
            "reference_policy_p90_cells": _p90(errs), "reference_policy_readings_mean": round(float(np.mean(used)), 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--eim-cases", type=int, default=20)
    ap.add_argument("--pings", type=int, default=30)
    ap.add_argument("--beacons", type=int, default=100, help="on-board LOCATE beacons (0: skip the on-board keys)")
    a = ap.parse_args(argv)
    missing = S.missing_tools()
    if missing:
        print(f"bench/avr.py: missing {', '.join(missing)} (firmware/install-deps.sh)", file=sys.stderr)
        return 2
    r = run(a.eim_cases, a.pings)
    if a.beacons > 0:
        r.update(run_onboard(a.beacons))
    if a.json:
        print(json.dumps(r))
        return 0
    print("SeReS reference firmware on simulated ATmega128 @ 4 MHz")
    print(f"  EIM (3 readings, model aspect)  {r['eim_ms_at_4mhz']:8.2f} ms  median, max {r['eim_max_ms_at_4mhz']:.2f} ms"
          f"   ({r['eim_cycles']} cycles; target <= {EIM_TARGET_MS:g} ms)")
    print(f"  EIM (generic quartics)          {r['eim_generic_ms_at_4mhz']:8.2f} ms  median, max "
          f"{r['eim_generic_max_ms_at_4mhz']:.2f} ms")
    print(f"  paper's Newton-Raphson EIM      {PAPER_EIM_S[0]:g}-{PAPER_EIM_S[1]:g} s   "
          f"(x{r['eim_speedup_vs_paper']} faster at the low end)")
    print(f"  Bayes 24x24 update (fixed pt)   {r['bayes_update_ms_at_4mhz']:8.2f} ms  mean, max "
          f"{r['bayes_update_max_ms_at_4mhz']:.2f} ms   (target <= {BAYES_TARGET_MS:g} ms)")
    print(f"  PING round trip @ 38400 baud    {r['ping_rtt_ms']:8.2f} ms  median (wire alone {r['ping_wire_ms']} ms)")
    print(f"  flash {r['flash_bytes']} bytes, SRAM {r['sram_bytes']} of 4096 bytes "
          f"(stack margin {r['stack_margin_bytes']} bytes; deepest stack seen {r['stack_peak_bytes']} bytes)")
    print(f"  cross-check: marker pin {r['marker_cycles_total']} cycles vs firmware stamp {r['firmware_cycles_total']}")
    for key, (op, target) in ONBOARD_TARGETS.items():
        if key in r:
            print(f"  {key:28s} {r[key]!s:>10}   (target {op} {target})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
