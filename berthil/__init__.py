"""berthil: hardware-in-the-loop bridge for the BERT II humanoid arm.

Data flows bus → driver → controller → driver → bus; state → telemetry/log.
See README.md for the layout.
"""

from berthil import _native

_native.install()  # compiled or interpreted per-frame modules, before any is imported

__version__ = "0.1.0"
