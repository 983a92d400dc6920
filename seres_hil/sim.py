"""The reference firmware on a simulated ATmega128 (simavr): ``seres-hil sim``, processor in the loop.

``firmware/`` holds the C firmware and ``firmware/sim/harness.c``, a simavr harness that bridges UART0 to
a pty and asks the host, over a line protocol on its stdin/stdout, for the voltage of each ADC
conversion given the servo pose it measured on the PWM pins. The beacon (``mock_device.physics``) stays
on the host, outside the firmware, as on a bench: the firmware only ever sees ADC counts.

Python API::

    with Simulator(preset="bench", source=(17, 17), seed=1) as sim:
        port = sim.port                      # /dev/pts/N, speak protocol v1 to it
        ...
        sim.marker_spans()                   # CPU cycles of each firmware compute (EIM / Bayes) marker

CLI: ``seres-hil sim [--preset ideal|bench] [--source YAW,PITCH] [--seed N] [--response-table CSV]``
builds the firmware if needed, prints the pty path as the first line and serves until SIGINT/SIGTERM.

Also: the host side of the firmware's optional on-board computation messages (types 0x10-0x1F,
documented in ``firmware/README.md``): dataclasses, a small raw client, and numpy references (the EIM in
float64 and the fixed-point Bayes update bit for bit) that the tests compare with.

This module is the command; the parts live in their own modules and every name is re-exported here
(``from seres_hil import sim as S; S.Simulator``):

- ``sim_build``: image and harness paths, the toolchain check, ``build()``, ``firmware_size()``
- ``sim_physics``: ``PhysicsServer``, the ADC conversions answered from the mock's physics
- ``sim_harness``: ``Simulator``, the harness process, its pty and its physics/marker/reset line protocol
- ``sim_messages``: the optional messages' dataclasses and ``decode_any``
- ``sim_client``: ``RawClient``
- ``sim_reference``: ``eim_reference``, ``bayes_fixed_reference``, ``bayes_float_reference``
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .argtypes import seed as seed_arg
from .sim_build import (
    ELF,
    F_CPU,
    FIRMWARE_DIR,
    HARNESS,
    IMAGES,
    ROOT,
    TEST_ELF,
    SimError,
    build,
    firmware_size,
    missing_tools,
)
from .sim_client import RawClient
from .sim_harness import MARK_PIN, Simulator
from .sim_messages import (
    BAYES_TABLE,
    OPTIONAL,
    OPTIONAL_BY_TYPE,
    BayesGet,
    BayesModel,
    BayesReset,
    BayesResult,
    BayesRow,
    BayesUpdate,
    Eim,
    EimResult,
    Stall,
    decode_any,
)
from .sim_physics import ADC_MAX, FACE_YAW_STEP_DEG, VREF_MV, PhysicsServer, counts_to_mv
from .sim_reference import (
    BAYES_CELL_CDEG,
    BAYES_N,
    EXP_Q16,
    VAR_MAX_Q8,
    VAR_MIN_Q8,
    bayes_fixed_reference,
    bayes_float_reference,
    eim_reference,
)

__all__ = [
    # sim_build: images, harness, toolchain
    "ROOT",
    "FIRMWARE_DIR",
    "ELF",
    "TEST_ELF",
    "IMAGES",
    "HARNESS",
    "F_CPU",
    "SimError",
    "missing_tools",
    "build",
    "firmware_size",
    # sim_physics: the ADC answered from the mock's physics
    "ADC_MAX",
    "VREF_MV",
    "FACE_YAW_STEP_DEG",
    "counts_to_mv",
    "PhysicsServer",
    # sim_harness: the simulator
    "MARK_PIN",
    "Simulator",
    # sim_messages: the optional on-board messages
    "Eim",
    "EimResult",
    "BayesReset",
    "BAYES_TABLE",
    "BayesModel",
    "BayesUpdate",
    "BayesResult",
    "BayesGet",
    "BayesRow",
    "Stall",
    "OPTIONAL",
    "OPTIONAL_BY_TYPE",
    "decode_any",
    # sim_client
    "RawClient",
    # sim_reference: numpy references
    "eim_reference",
    "EXP_Q16",
    "BAYES_N",
    "BAYES_CELL_CDEG",
    "VAR_MIN_Q8",
    "VAR_MAX_Q8",
    "bayes_fixed_reference",
    "bayes_float_reference",
    # this module: the command
    "main",
]


# --- CLI ------------------------------------------------------------------------------------------------------
def _parse_source(text: str) -> tuple[float, float]:
    try:
        y, p = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--source wants YAW,PITCH in degrees, got {text!r}") from None
    return y, p


def main(argv: Sequence[str] | None = None) -> int:
    """``seres-hil sim``: build the firmware if needed, run it under simavr, print the pty, serve."""
    ap = argparse.ArgumentParser(
        prog="seres-hil sim",
        allow_abbrev=False,
        description=(
            "Run the SeReS reference firmware on a simulated ATmega128 (simavr) with the mock's light physics. "
            "Prints the pty path first, then serves until SIGINT/SIGTERM."
        ),
    )
    ap.add_argument("--preset", choices=("ideal", "bench"), default="bench", help="light physics preset")
    ap.add_argument(
        "--source",
        type=_parse_source,
        default=(0.0, 0.0),
        metavar="YAW,PITCH",
        help="beacon direction in degrees (default 0,0)",
    )
    ap.add_argument("--seed", type=seed_arg, default=0, help="noise seed (default 0)")
    ap.add_argument("--response-table", metavar="CSV", help="measured response table (mock format)")
    ap.add_argument("--distance-cm", type=float, default=30.0, help="beacon distance (default 30 cm)")
    ap.add_argument(
        "--speed", type=float, default=1.0, help="simulated time per wall-clock time (1 = real time, 0 = unthrottled)"
    )
    ap.add_argument(
        "--no-hold", action="store_true", help="start the CPU at once instead of when a client opens the pty"
    )
    ap.add_argument("--eeprom", metavar="FILE", help="keep the module's EEPROM in FILE across runs")
    ap.add_argument(
        "--image",
        choices=tuple(IMAGES),
        default="release",
        help="firmware image: release (default, as flashed) or test (adds test hooks such as 0x1F STALL)",
    )
    ap.add_argument("-v", "--verbose", action="store_true", help="show the harness's log on stderr")
    ap.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (port, preset, source, seed) instead of the bare pty path",
    )
    args = ap.parse_args(argv)
    if args.speed < 0:
        ap.error("--speed must be >= 0")
    if args.response_table and not Path(args.response_table).is_file():
        ap.error(f"--response-table {args.response_table}: no such file")
    if args.eeprom and not Path(args.eeprom).resolve().parent.is_dir():
        ap.error(f"--eeprom {args.eeprom}: no such directory {Path(args.eeprom).parent}")
    try:
        sim = Simulator(
            preset=args.preset,
            source=args.source,
            seed=args.seed,
            response_table=args.response_table,
            distance_cm=args.distance_cm,
            speed=args.speed,
            hold=not args.no_hold,
            eeprom=args.eeprom,
            verbose=args.verbose,
            image=args.image,
        )
    except ValueError as e:
        print(f"seres-hil sim: {e}", file=sys.stderr)
        return 2
    stopping: list[int] = []  # a list append takes no lock: safe however often a signal comes (not Event.set)

    def on_signal(signum, frame):  # noqa: ARG001
        stopping.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            port = sim.start()
        except SimError as e:
            print(f"seres-hil sim: {e}", file=sys.stderr)
            return 2
        if args.json:
            import json

            print(
                json.dumps(
                    {
                        "port": port,
                        "preset": args.preset,
                        "source": list(args.source),
                        "seed": args.seed,
                        "distance_cm": args.distance_cm,
                    }
                ),
                flush=True,
            )
        else:
            print(port, flush=True)
        print(
            f"seres-hil sim: firmware on simulated ATmega128 at {port} (preset {args.preset}, "
            f"source {args.source[0]:g},{args.source[1]:g}, seed {args.seed}); Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        while not stopping and sim.running:
            time.sleep(0.2)
        if not sim.running and not stopping:
            print("seres-hil sim: the harness ended: " + " | ".join(sim.stderr_tail[-5:]), file=sys.stderr)
            return 1
        return 0
    finally:
        sim.stop()
        for s, h in old.items():
            signal.signal(s, h)


if __name__ == "__main__":
    raise SystemExit(main())
