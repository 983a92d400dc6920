"""The dashboard's single session-wide run state: one module, one job at a time, behind one lock.

Everything a browser can ask for (connect, sweep, fit, trial, step, abort) goes through a ``Session``. A
request returns at once: the work runs on the session's worker thread, never on viser's callback threads,
and a second request while a job runs is refused with a message naming the running job — so two browsers
cannot start two sweeps on one module; both see the one run.

The session talks to the module only through ``seres_hil.link.Module`` (the wire) and knows nothing of a
mock's truth. Views subscribe with ``on(listener)`` and get ``(event, data)`` calls on the worker thread:

    "run"       the run state changed (``data``: the state dict, see ``run_state``)
    "connected" / "disconnected"
    "pose"      ``{"yaw", "pitch"}`` degrees, the reported pose
    "record"    a sweep record (start / point / stop), the same dicts the file writer gets
    "fit"       a new model was fitted (``{"stats": ...}``)
    "model"     a model was loaded or fitted
    "trial"     the live trial changed (a reading was taken; ``self.trial`` holds the readings and results)
    "trials"    a trial finished and joined ``self.history``
    "prompt"    an operator prompt is waiting (``{"text"}``) / "prompt-done"
    "message"   ``{"level": "info"|"warning"|"error", "text"}``

`Session` is assembled from `session_core.SessionCore` (the state, the events, the worker, abort, pause and
the operator prompts) and the jobs by kind: `connect_jobs.ConnectJobs`, `calibration_jobs.CalibrationJobs`
(sweeps, fit, model files) and `trial_jobs.TrialJobs`; every name defined here before is importable from here.
"""

from __future__ import annotations

from .calibration_jobs import CalibrationJobs, fit_sweeps
from .connect_jobs import ConnectJobs
from .session_core import Aborted, Listener
from .trial_jobs import PLANS, WORKSPACE_LIMIT_DEG, LiveTrial, TrialJobs, parse_truth, plan_poses

__all__ = [
    "PLANS",
    "WORKSPACE_LIMIT_DEG",
    "Aborted",
    "Listener",
    "LiveTrial",
    "Session",
    "fit_sweeps",
    "parse_truth",
    "plan_poses",
]


class Session(ConnectJobs, CalibrationJobs, TrialJobs):
    """One module, one job at a time. Thread-safe; see the module docstring for events."""
