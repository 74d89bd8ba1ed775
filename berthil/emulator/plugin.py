"""The python-can interface ``berthil``: a bus with an emulated BERT II arm on it.

Registered through the ``can.interface`` entry point, so any python-can program gets
an arm to talk to::

    bus = can.Bus(interface="berthil", channel="anything")
    python -m can.viewer -i berthil -c arm
    python -m can.logger -i berthil -c arm

What you get: an ordinary python-can bus (``send``, ``recv``, filters, notifiers) on
a private ``virtual`` channel, with :class:`~berthil.emulator.runner.EmulatedArm`
running in a thread on the same channel. Defaults: ``config/default.yaml``, real-time
mode, drives that enter OPERATIONAL by themselves after boot-up (so a SYNC alone is
answered with four TPDO1; a CANopen master can still reset, stop and start them).
``channel`` only names the bus: two ``berthil`` buses never share an arm.

Keyword arguments (``--bus-kwargs`` on python-can's command-line tools); any other is
refused with a :class:`can.CanInitializationError` naming it (a typo such as
``config='x.yaml'`` must not leave you with the defaults):

* ``config_files``: YAML files layered on the defaults (a list, or one string with
  ``;`` between files);
* ``overrides``: ``key.path=value`` assignments (a list, or one string with ``;``);
* ``mode``: ``realtime`` (default) or ``lockstep``;
* ``auto_operational``: default true; booleans are ``true`` / ``false`` only;
* ``receive_own_messages``: python-can's, default false;
* ``bitrate``: python-can's generic bit rate (e.g. from ``CAN_BITRATE``): sets
  ``bus.bitrate_bit_per_s`` (the bus-load model's; the emulated bus has no wire);
* ``fd``, ``data_bitrate``, ``timing``: accepted only as "classic CAN" (false / none),
  as python-can's config may pass them; ``single_handle`` (python-can's command-line
  tools always pass it) means nothing here.

``bus.arm`` is the emulated arm (fault injection, ground truth). ``shutdown()``
stops the emulator thread and closes both ends; it is safe to call twice, and a bus
still open when the interpreter exits is shut down then (an :mod:`atexit` hook), so a
script that forgets it exits cleanly.
"""

from __future__ import annotations

import difflib
import itertools
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from can.typechecking import AutoDetectedConfig

    from berthil.emulator.runner import EmulatedArm

_numbers = itertools.count()
ACCEPTED_KWARGS = (
    "config_files",
    "overrides",
    "mode",
    "auto_operational",
    "receive_own_messages",
    "bitrate",
    "fd",
    "data_bitrate",
    "timing",
    "single_handle",
)
"""Every keyword argument the plugin takes (besides ``channel`` and ``can_filters``)."""


def _strings(value: str | Sequence[str] | None) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return [part.strip() for part in value.split(";") if part.strip()]
    return [str(v) for v in value]


def _flag(value: bool | str, name: str) -> bool:
    """``True``/``False`` or the words ``true``/``false`` (any case), as berthil's YAML."""
    if isinstance(value, bool):
        return value
    text = value.strip().lower() if isinstance(value, str) else None
    if text == "true":
        return True
    if text == "false":
        return False
    raise can.CanInitializationError(f"berthil: {name} must be true or false, got {value!r}")


def _generic_overrides(kwargs: dict[str, Any]) -> list[str]:
    """Check the keyword arguments besides the plugin's own; python-can's generic ones that
    mean something here become config overrides.

    Raises:
        can.CanInitializationError: an unknown keyword, or CAN FD asked for.
    """
    unknown = sorted(set(kwargs) - set(ACCEPTED_KWARGS))
    if unknown:
        hints = []
        for name in unknown:
            close = difflib.get_close_matches(name, ACCEPTED_KWARGS, n=1)
            hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise can.CanInitializationError(
            f"berthil: unknown keyword argument(s) {', '.join(hints)}; accepted:"
            f" {', '.join(ACCEPTED_KWARGS)}"
        )
    out: list[str] = []
    bitrate = kwargs.get("bitrate")
    if bitrate is not None:
        if type(bitrate) is not int:
            raise can.CanInitializationError(
                f"berthil: bitrate must be an integer [bit/s], got {bitrate!r}"
            )
        out.append(f"bus.bitrate_bit_per_s={bitrate}")
    if kwargs.get("fd") not in (None, False) or kwargs.get("data_bitrate") is not None:
        raise can.CanInitializationError("berthil: the BERT II bus is classic CAN, not CAN FD")
    if kwargs.get("timing") is not None:
        raise can.CanInitializationError(
            "berthil: bit timing is not configurable on the emulated bus (give bitrate)"
        )
    return out


class BerthilBus(can.BusABC):
    """A python-can bus with an emulated BERT II arm (see the module docstring).

    Raises:
        can.CanInitializationError: the config is invalid or the emulator failed to
            start (the berthil error is the cause).
    """

    def __init__(
        self,
        channel: Any = "berthil",
        can_filters: Any = None,
        *,
        config_files: str | Sequence[str] | None = None,
        overrides: str | Sequence[str] | None = None,
        mode: str = "realtime",
        auto_operational: bool | str = True,
        receive_own_messages: bool | str = False,
        **kwargs: Any,
    ) -> None:
        generic = _generic_overrides(kwargs)
        from berthil.config import load_config
        from berthil.emulator.runner import EmulatedArm, close_at_exit
        from berthil.errors import BerthilError

        self._inner: can.BusABC | None = None
        self.arm: EmulatedArm | None = None
        name = "berthil" if channel is None else str(channel)
        private = f"berthil-plugin-{os.getpid()}-{next(_numbers)}"
        from berthil.bus.virtual import FastVirtualBus

        inner = FastVirtualBus(
            channel=private,
            receive_own_messages=_flag(receive_own_messages, "receive_own_messages"),
        )
        try:
            if mode not in ("realtime", "lockstep"):
                raise can.CanInitializationError(
                    f"berthil: mode must be 'realtime' or 'lockstep', got {mode!r}"
                )
            cfg = load_config(
                _strings(config_files),
                [*generic, *_strings(overrides), "bus.interface=virtual", f"bus.channel={private}"],
            )
            arm = EmulatedArm(
                cfg,
                mode=mode,  # type: ignore[arg-type]
                auto_operational=_flag(auto_operational, "auto_operational"),
            )
            arm.start()
        except BerthilError as exc:
            inner.shutdown()
            raise can.CanInitializationError(f"berthil: {exc}") from exc
        except BaseException:
            inner.shutdown()
            raise
        self._inner = inner
        self.arm = arm
        close_at_exit(self)  # a script that never calls shutdown() still exits cleanly
        self.channel = name
        self.channel_info = (
            f"berthil emulated BERT II arm {name!r} ({mode}, nodes {list(cfg.bus.node_ids)},"
            f" {cfg.bus.control_rate_hz:g} Hz) on virtual channel {private!r}"
        )
        super().__init__(channel=name, can_filters=can_filters)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._usable().send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._usable().recv(timeout), False

    def _usable(self) -> can.BusABC:
        """The inner bus; raises if shut down or if the emulated arm's thread died."""
        inner = self._inner
        if inner is None:
            raise can.CanOperationError("berthil bus is shut down")
        arm = self.arm
        if arm is not None and arm.error is not None:
            raise can.CanOperationError(
                f"berthil: the emulated arm stopped: {type(arm.error).__name__}: {arm.error}"
            ) from arm.error
        return inner

    def close(self) -> None:
        """The same as :meth:`shutdown`."""
        self.shutdown()

    def shutdown(self) -> None:
        """Stop the emulator thread, close both ends; safe to call twice.

        Raises:
            the error that stopped the emulator thread, if any (after closing).
        """
        if self._is_shutdown:
            return
        super().shutdown()
        arm, self.arm = self.arm, None
        inner, self._inner = self._inner, None
        try:
            if arm is not None:
                arm.close()
        finally:
            if inner is not None:
                inner.shutdown()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        return [{"interface": "berthil", "channel": "berthil"}]


__all__ = ["ACCEPTED_KWARGS", "BerthilBus"]
