"""The bench session as one procedure: phases as data, measurements with limits, a test record.

The phases (``phases.phases()``): link check; yaw, pitch and (by default) raster sweeps; the fit; the model
checks; K verification trials, each after an operator prompt "place the beacon at (θ, φ)"; the record.
``engine.execute`` runs them for the CLI (``seres-hil procedure``, in ``cli``) and can run them for a
dashboard: prompts and events are callables. See docs/PROCEDURE.md.
"""

from .engine import ProcedureError, execute, first_unfinished, new_procedure_record, record_limits
from .phases import Context, Declined, Options, Phase, PhaseError, paper_plan_locate, phases, pick_localizer

__all__ = [
    "Context",
    "Declined",
    "Options",
    "Phase",
    "PhaseError",
    "ProcedureError",
    "execute",
    "first_unfinished",
    "new_procedure_record",
    "paper_plan_locate",
    "phases",
    "pick_localizer",
    "record_limits",
]
