"""Fuzzing both ends of a running lock-step bus (issue 8 acceptance): 10^4 random frames
(every identifier, length 0..8) into the emulator and 10^4 into the master, and the same
with protocol-aware forged frames. ``tools/fuzz_bus.py`` runs 10^6 (RELIABILITY.md)."""

from __future__ import annotations

import pytest

from berthil.session.fuzz import fuzz_lockstep


@pytest.mark.parametrize("protocol_aware", [False, True], ids=["random", "forged"])
def test_the_emulator_keeps_answering_and_the_master_decodes_nothing_forged(
    protocol_aware: bool,
) -> None:
    report = fuzz_lockstep(
        frames_to_emulator=10_000,
        frames_to_master=10_000,
        cycles=400,
        seed=8,
        protocol_aware=protocol_aware,
    )
    assert report.errors == []  # no exception, on either end
    assert report.frames_to_emulator == report.frames_to_master == 10_000
    assert report.forged_fresh == 0 and report.fresh_checked > 1000
    assert report.syncs_answered_after and report.sdo_answered_after
    rejected_by_master = sum(report.master_rejected.values()) + report.master_late
    assert rejected_by_master > 500  # the frames did reach the master's checks ...
    assert report.emulator_malformed + sum(report.emulator_rejected_commands.values()) > 200
    if protocol_aware:  # ... and the forged ones were caught by the checks made for them
        for reason in ("skipped_counter", "implausible", "conflict"):
            assert report.master_rejected[reason] > 0, reason
