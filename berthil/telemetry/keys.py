"""The Zenoh key space of one robot, ``berthil/<robot>/…`` (documented in README.md).

=========================  ===========================  ==========================================
key                        schema                       what
=========================  ===========================  ==========================================
``…/control``              ``berthil.ControlSample``    one per control cycle
``…/drives``               ``berthil.DrivesSample``     health, status bits, rejected frames
``…/truth``                ``berthil.TruthSample``      emulator ground truth (emulator only)
``…/events``               ``berthil.Event``            state changes, faults, experiment phases
``…/can``                  ``berthil.CanFrameBatch``    every CAN frame, batched per flush
``…/alive``                liveliness token             present while a controller runs
``…/config``               queryable (JSON)             running config, calibration, session
``…/params/<key.path>``    put (JSON value)             parameter requests; only if enabled
=========================  ===========================  ==========================================

In the MCAP log each key is a channel (topic = the key); ``…/can`` is stored as one
``berthil.CanFrame`` message per frame, and ``…/joint_states`` (``foxglove.JointStates``,
log only) is derived from ``…/control``.

Pure: stdlib and msgspec only.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec

from berthil.telemetry.schemas import (
    CanFrame,
    CanFrameBatch,
    ControlSample,
    DrivesSample,
    Event,
    FoxgloveJointStates,
    TruthSample,
)

PREFIX = "berthil"


@dataclass(frozen=True, slots=True)
class KeySpace:
    """The keys of one robot (``robot`` is one key-expression chunk, e.g. ``bert2``)."""

    robot: str

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.robot}"

    @property
    def control(self) -> str:
        return f"{self.root}/control"

    @property
    def drives(self) -> str:
        return f"{self.root}/drives"

    @property
    def truth(self) -> str:
        return f"{self.root}/truth"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    @property
    def can(self) -> str:
        return f"{self.root}/can"

    @property
    def joint_states(self) -> str:
        """Log-only channel of ``foxglove.JointStates``."""
        return f"{self.root}/joint_states"

    @property
    def alive(self) -> str:
        return f"{self.root}/alive"

    @property
    def config(self) -> str:
        return f"{self.root}/config"

    @property
    def params(self) -> str:
        """Prefix of the parameter channel: ``…/params/<key.path>``."""
        return f"{self.root}/params"

    @property
    def all(self) -> str:
        """Every key of this robot."""
        return f"{self.root}/**"

    def published(self) -> dict[str, type[msgspec.Struct]]:
        """Each published key and its message type (Zenoh)."""
        return {
            self.control: ControlSample,
            self.drives: DrivesSample,
            self.truth: TruthSample,
            self.events: Event,
            self.can: CanFrameBatch,
        }

    def logged(self) -> dict[str, type[msgspec.Struct]]:
        """Each MCAP channel (topic) and its message type."""
        return {
            self.control: ControlSample,
            self.drives: DrivesSample,
            self.truth: TruthSample,
            self.events: Event,
            self.can: CanFrame,
            self.joint_states: FoxgloveJointStates,
        }


ALIVE_ANY = f"{PREFIX}/*/alive"
"""Liveliness key expression matching every running controller."""


__all__ = ["ALIVE_ANY", "PREFIX", "KeySpace"]
