"""seres-hil: hardware-in-the-loop tool and calibration app for the SeReS module's IR docking detector."""

import os as _os

# The tool's numerical work is many small matrix products (the policy's quadrature, a few hundred by a
# few hundred): BLAS threads only contend with the rest of the process for them, up to 40 times slower
# on a busy 2-core host. One thread unless the user says otherwise; set before numpy is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
