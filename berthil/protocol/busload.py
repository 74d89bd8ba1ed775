"""Bus-load model of the BERT II drive bus: pure arithmetic, shown line by line.

A classic CAN 2.0A data frame (11-bit identifier) with ``n`` data bytes is
``47 + 8 n`` bits long without bit stuffing, counting the 3-bit inter-frame
space. Stuffing can add at most ``floor((34 + 8 n - 1) / 4)`` bits: the 34
stuffable bits of the header and CRC plus the ``8 n`` data bits, one stuff
bit per 4 after the first (Davis et al., "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", 2007). So a
SYNC is 47..55 bits, a 4-byte command 79..95, an 8-byte feedback 111..135.

One control cycle carries a SYNC, one RPDO1 command and one TPDO1 per drive,
the TPDO2 of every drive on every N-th SYNC (``n_drives / N`` frames per
cycle on average) and the heartbeats (``n_drives / (period x rate)`` frames
per cycle). EMCY and SDO traffic is sporadic and not counted.

Pure module: stdlib only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from berthil.errors import BusLoadError
from berthil.protocol.codec import (
    DLC_COMMAND,
    DLC_FEEDBACK_FAST,
    DLC_FEEDBACK_SLOW,
    DLC_HEARTBEAT,
    DLC_SYNC,
    HEARTBEAT_PRODUCER_TIME_MS_DEFAULT,
    TPDO2_EVERY_N_SYNC_DEFAULT,
)

FRAME_OVERHEAD_BITS: int = 47
"""Bits of a classic 11-bit data frame besides the data, incl. the 3-bit IFS [bit]."""
STUFFABLE_HEADER_BITS: int = 34
"""Bits of the header and CRC exposed to stuffing in an 11-bit data frame [bit]."""


def frame_bits(n_data_bytes: int) -> int:
    """Length of a classic CAN 2.0A data frame without stuffing: 47 + 8 n [bit]."""
    _check_dlc(n_data_bytes)
    return FRAME_OVERHEAD_BITS + 8 * n_data_bytes


def stuff_bits_worst(n_data_bytes: int) -> int:
    """Largest number of stuff bits in that frame: floor((34 + 8 n - 1) / 4) [bit]."""
    _check_dlc(n_data_bytes)
    return (STUFFABLE_HEADER_BITS + 8 * n_data_bytes - 1) // 4


def frame_bits_worst(n_data_bytes: int) -> int:
    """Length of the frame with worst-case stuffing [bit]."""
    return frame_bits(n_data_bytes) + stuff_bits_worst(n_data_bytes)


def _check_dlc(n_data_bytes: int) -> None:
    if type(n_data_bytes) is not int or not 0 <= n_data_bytes <= 8:
        raise ValueError(f"a classic CAN frame has 0..8 data bytes, got {n_data_bytes!r}")


@dataclass(frozen=True)
class FrameLoad:
    """One frame type's share of a cycle."""

    name: str
    n_data_bytes: int
    bits_nominal: int
    """Bits of one frame without stuffing [bit]."""
    bits_worst: int
    """Bits of one frame with worst-case stuffing [bit]."""
    frames_per_cycle: float
    """Average number of these frames per control cycle."""
    count_text: str
    """How ``frames_per_cycle`` was obtained, e.g. ``"4 / 50"``."""

    @property
    def bits_per_cycle_nominal(self) -> float:
        return self.bits_nominal * self.frames_per_cycle

    @property
    def bits_per_cycle_worst(self) -> float:
        return self.bits_worst * self.frames_per_cycle


@dataclass(frozen=True)
class BusLoadReport:
    """Bus load of the configured cycle; :meth:`report` shows the arithmetic."""

    n_drives: int
    control_rate_hz: float
    bit_rate_bps: float
    tpdo2_every_n_sync: int
    heartbeat_period_s: float | None
    """Producer heartbeat time [s], ``None`` if heartbeats are off."""
    frames: tuple[FrameLoad, ...]

    @property
    def bits_per_cycle_nominal(self) -> float:
        """Bits per control cycle without stuffing [bit]."""
        return math.fsum(f.bits_per_cycle_nominal for f in self.frames)

    @property
    def bits_per_cycle_worst(self) -> float:
        """Bits per control cycle with worst-case stuffing [bit]."""
        return math.fsum(f.bits_per_cycle_worst for f in self.frames)

    @property
    def bits_per_s_nominal(self) -> float:
        """Bits per second without stuffing [bit/s]."""
        return self.bits_per_cycle_nominal * self.control_rate_hz

    @property
    def bits_per_s_worst(self) -> float:
        """Bits per second with worst-case stuffing [bit/s]."""
        return self.bits_per_cycle_worst * self.control_rate_hz

    @property
    def load_nominal(self) -> float:
        """Fraction of the bit rate used without stuffing [1]."""
        return self.bits_per_s_nominal / self.bit_rate_bps

    @property
    def load_worst(self) -> float:
        """Fraction of the bit rate used with worst-case stuffing [1]."""
        return self.bits_per_s_worst / self.bit_rate_bps

    @property
    def max_control_rate_hz_worst(self) -> float:
        """Control rate at which the worst case would fill the bus completely [Hz]."""
        return self.bit_rate_bps / self.bits_per_cycle_worst

    def report(self) -> str:
        """The arithmetic, one line per frame type, then per cycle, per second and load."""
        heartbeat = (
            "heartbeats off"
            if self.heartbeat_period_s is None
            else f"heartbeat every {self.heartbeat_period_s * 1000:g} ms"
        )
        head = (
            f"CAN bus load: classic CAN 2.0A (11-bit ids), {self.bit_rate_bps:,.0f} bit/s, "
            f"control rate {self.control_rate_hz:g} Hz, {self.n_drives} drives, "
            f"TPDO2 every {self.tpdo2_every_n_sync} SYNC, {heartbeat}"
        )
        rule = "bits/frame = 47 + 8n (incl. 3-bit IFS); worst case adds floor((34 + 8n - 1)/4)"
        columns = (
            f"{'frame':<22}{'n [B]':>6}{'bits':>6}{'worst':>7}  "
            f"{'frames/cycle':<28}{'bits/cycle':>11}{'worst':>10}"
        )
        lines = [head, rule, columns]
        for f in self.frames:
            count = f.count_text
            if count != f"{f.frames_per_cycle:g}":
                count = f"{count} = {f.frames_per_cycle:.4g}"
            lines.append(
                f"{f.name:<22}{f.n_data_bytes:>6}{f.bits_nominal:>6}{f.bits_worst:>7}  "
                f"{count:<28}{f.bits_per_cycle_nominal:>11.1f}{f.bits_per_cycle_worst:>10.1f}"
            )
        pad = 22 + 6 + 6 + 7 + 2 + 28
        lines.append(
            f"{'per cycle [bit]':<{pad}}"
            f"{self.bits_per_cycle_nominal:>11.1f}{self.bits_per_cycle_worst:>10.1f}"
        )
        lines.append(
            f"{f'per second (x {self.control_rate_hz:g} Hz) [bit/s]':<{pad}}"
            f"{self.bits_per_s_nominal:>11,.0f}{self.bits_per_s_worst:>10,.0f}"
        )
        lines.append(
            f"{f'load (/ {self.bit_rate_bps:,.0f} bit/s)':<{pad}}"
            f"{self.load_nominal * 100:>10.2f}%{self.load_worst * 100:>9.2f}%"
        )
        lines.append(
            f"worst case fills the bus at ~{self.max_control_rate_hz_worst:,.0f} Hz control rate"
        )
        return "\n".join(lines)


def compute_bus_load(
    n_drives: int = 4,
    control_rate_hz: float = 500.0,
    bit_rate_bps: float = 1_000_000.0,
    tpdo2_every_n_sync: int = TPDO2_EVERY_N_SYNC_DEFAULT,
    heartbeat_period_s: float | None = HEARTBEAT_PRODUCER_TIME_MS_DEFAULT / 1000.0,
    master_heartbeat: bool = False,
) -> BusLoadReport:
    """Bus load of one control cycle of the BERT II bus.

    Args:
        n_drives: number of drives on the bus [1..127].
        control_rate_hz: SYNC rate [Hz], > 0.
        bit_rate_bps: nominal CAN bit rate [bit/s], > 0.
        tpdo2_every_n_sync: TPDO2 transmission type N [1..240].
        heartbeat_period_s: producer heartbeat time of the drives [s], > 0, or ``None``
            if heartbeats are off.
        master_heartbeat: also count one heartbeat from the master at the same period.

    Raises:
        ValueError: an argument is out of range (a programming error; the config layer
            checks user input first).
    """
    if type(n_drives) is not int or not 1 <= n_drives <= 127:
        raise ValueError(f"n_drives must be an int in 1..127, got {n_drives!r}")
    for name, value in (("control_rate_hz", control_rate_hz), ("bit_rate_bps", bit_rate_bps)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if type(tpdo2_every_n_sync) is not int or not 1 <= tpdo2_every_n_sync <= 240:
        raise ValueError(
            f"tpdo2_every_n_sync must be an int in 1..240 (CiA 301 synchronous "
            f"transmission types), got {tpdo2_every_n_sync!r}"
        )
    if heartbeat_period_s is not None and not (
        isinstance(heartbeat_period_s, (int, float))
        and math.isfinite(heartbeat_period_s)
        and heartbeat_period_s > 0
    ):
        raise ValueError(f"heartbeat_period_s must be > 0 or None, got {heartbeat_period_s!r}")

    def line(name: str, dlc: int, frames: float, count_text: str) -> FrameLoad:
        return FrameLoad(name, dlc, frame_bits(dlc), frame_bits_worst(dlc), frames, count_text)

    n = n_drives
    frames = [
        line("SYNC", DLC_SYNC, 1.0, "1"),
        line("RPDO1 command", DLC_COMMAND, float(n), f"{n}"),
        line("TPDO1 feedback fast", DLC_FEEDBACK_FAST, float(n), f"{n}"),
        line(
            "TPDO2 feedback slow",
            DLC_FEEDBACK_SLOW,
            n / tpdo2_every_n_sync,
            f"{n} / {tpdo2_every_n_sync}",
        ),
    ]
    if heartbeat_period_s is not None:
        producers = n + (1 if master_heartbeat else 0)
        frames.append(
            line(
                "heartbeat",
                DLC_HEARTBEAT,
                producers / (heartbeat_period_s * control_rate_hz),
                f"{producers} / ({heartbeat_period_s:g} s x {control_rate_hz:g} Hz)",
            )
        )
    return BusLoadReport(
        n_drives=n,
        control_rate_hz=float(control_rate_hz),
        bit_rate_bps=float(bit_rate_bps),
        tpdo2_every_n_sync=tpdo2_every_n_sync,
        heartbeat_period_s=None if heartbeat_period_s is None else float(heartbeat_period_s),
        frames=tuple(frames),
    )


def check(
    report: BusLoadReport,
    warn_above: float = 0.50,
    refuse_above: float = 0.80,
    accept_overload: bool = False,
) -> list[str]:
    """Judge a bus load: warnings to show, or :class:`BusLoadError` if it does not fit.

    Args:
        report: from :func:`compute_bus_load`.
        warn_above: worst-case load above which a warning is returned [1].
        refuse_above: worst-case load above which the cycle is refused [1].
        accept_overload: run anyway above ``refuse_above`` (a warning says so).

    Returns:
        Warning messages, empty if the worst-case load is at most ``warn_above``.

    Raises:
        BusLoadError: worst-case load above ``refuse_above`` and not ``accept_overload``;
            the message contains :meth:`BusLoadReport.report`.
    """
    if not 0 < warn_above <= refuse_above:
        raise ValueError(
            f"need 0 < warn_above <= refuse_above, got {warn_above!r} and {refuse_above!r}"
        )
    worst = report.load_worst
    warnings: list[str] = []
    if worst > refuse_above:
        summary = (
            f"worst-case bus load {worst:.1%} exceeds the limit of {refuse_above:.0%} "
            f"(nominal {report.load_nominal:.1%})"
        )
        if not accept_overload:
            raise BusLoadError(
                f"{summary}; lower bus.control_rate_hz, raise bus.bitrate_bit_per_s or set "
                f"bus.accept_overload=true (a virtual bus only)\n{report.report()}"
            )
        warnings.append(f"{summary}; accepted on request (bus.accept_overload=true)")
        if report.load_nominal > 1.0:
            warnings.append(
                f"nominal bus load {report.load_nominal:.1%} exceeds the bit rate: "
                "frames will be late or lost every cycle on a real bus"
            )
    elif worst > warn_above:
        warnings.append(
            f"worst-case bus load {worst:.1%} is above {warn_above:.0%} "
            f"(nominal {report.load_nominal:.1%})"
        )
    return warnings
