"""Benchmarks of the reference firmware on the simulated ATmega128 (simavr, 4 MHz): ``python bench/avr.py``.

Cycle counts are simulated CPU cycles, so the milliseconds are what a real ATmega128L at 4 MHz takes. The
on-board EIM and Bayes times come from the firmware's own cycle stamp (Timer3) and are cross-checked with
the harness's measurement of the compute marker pin (PC7). The PING round trip runs at real-time pacing
over the 38400-baud UART (wire time included) through the pty.

``--json`` prints one JSON object; otherwise a table. Targets: EIM <= 50 ms, Bayes update <= 100 ms; the
paper's Newton-Raphson EIM took 10-30 s on the same 4 MHz MCU.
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--eim-cases", type=int, default=20)
    ap.add_argument("--pings", type=int, default=30)
    a = ap.parse_args(argv)
    missing = S.missing_tools()
    if missing:
        print(f"bench/avr.py: missing {', '.join(missing)} (firmware/install-deps.sh)", file=sys.stderr)
        return 2
    r = run(a.eim_cases, a.pings)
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
