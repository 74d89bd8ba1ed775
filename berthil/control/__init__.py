"""Pure control laws of berthil: the adaptive compliance controller of the paper
(eqs. (3)–(18)) and the joint-space hold (:mod:`berthil.control.hold`) that the
calibration procedures and the controlled stop use. numpy and the arm model only."""
