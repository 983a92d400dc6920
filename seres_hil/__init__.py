"""seres-hil: hardware-in-the-loop tool and calibration app for the SeReS module's IR docking detector."""

__version__ = "0.1.0"
