"""The controller process (issue 10): the control law on a session, with its safety layer.

* :class:`~berthil.loop.controller.ControllerLoop` (``controller.py``): states, the cycle,
  controlled and immediate stops, observers;
* :class:`~berthil.loop.estimate.StateEstimator` (``estimate.py``): q, q̇, filtered F_ext;
* :class:`~berthil.loop.safety.SafetyMonitor` (``safety.py``): the stop causes.

An edge: it runs a :class:`~berthil.session.base.Session` (python-can underneath).
"""
