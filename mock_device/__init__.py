"""Emulator of the CONRO SeReS module: speaks protocol v1 (``protocol/SPEC.md``) and nothing else.

Modules, one concept each:

* ``physics``       the light: beacon, detector response, ADC noise (the truth; never on the wire)
* ``servo``         yaw/pitch servos: limits, slew speed, settle, backlash, slop, quantized reported pose
* ``clock``         virtual time (``time_scale``: 1 real time, 0 instant)
* ``faults``        seeded fault injection (drop, flip, dup, garbage, delay, jitter, reset, disconnect)
* ``wire``          output path: UART buffer, wire time at a baud rate, latency
* ``device``        ``MockModule``, the firmware: construction, power, transports, the truth; its parts:
  ``state`` (identity, counters, firmware state), ``uart`` (receive ring, decoding, transmit),
  ``mainloop`` (boot, waits, dispatch), ``info_requests`` and ``motion_requests`` (the core request
  handlers), ``onboard`` (MODEL_* and LOCATE)
* ``pty_server``, ``tcp_server``, ``protocol_mock`` (pyserial ``mock://``)   transports
* ``options``, ``cli``   option parsing shared by the command line and the URL handler
* ``registry``      named in-process modules for ``mock://?instance=NAME``
"""

from .device import MockModule
from .faults import FaultSpec
from .options import MockOptions
from .registry import get_instance, register_instance, unregister_instance

__all__ = ["MockModule", "FaultSpec", "MockOptions", "register_instance", "unregister_instance", "get_instance"]
