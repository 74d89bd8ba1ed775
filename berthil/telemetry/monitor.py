"""``berthil monitor``: the live state of a running controller, from another process.

:class:`MonitorState` keeps the latest ``…/control``, ``…/drives``, ``…/truth`` and the
recent ``…/events`` (Zenoh callbacks update it under a lock); :func:`render` draws it
with rich, :meth:`MonitorState.snapshot` gives the same content as JSON for scripts.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any

import msgspec

from berthil.telemetry.schemas import ControlSample, DrivesSample, Event, TruthSample


def late_threshold_s(config: Any) -> float:
    """The lateness above which a cycle is late [s], from a running config (plain dict:
    ``session.late_threshold_fraction`` of the period, as the session's deadline monitor
    counts); 0 when the config does not say."""
    try:
        return float(config["session"]["late_threshold_fraction"]) / float(
            config["bus"]["control_rate_hz"]
        )
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return 0.0


_control = msgspec.json.Decoder(ControlSample)
_drives = msgspec.json.Decoder(DrivesSample)
_truth = msgspec.json.Decoder(TruthSample)
_event = msgspec.json.Decoder(Event)


class MonitorState:
    """The latest of each key, counters over the whole watch (thread-safe)."""

    def __init__(
        self,
        joint_names: list[str] | None = None,
        max_events: int = 8,
        late_threshold_s: float = 0.0,
    ) -> None:
        self._lock = threading.Lock()
        self.late_threshold_s = late_threshold_s
        """A cycle whose ``lateness_s`` exceeds this counts as late [s]."""
        self.joint_names = list(joint_names or [])
        self.control: ControlSample | None = None
        self.drives: DrivesSample | None = None
        self.truth: TruthSample | None = None
        self.events: collections.deque[Event] = collections.deque(maxlen=max_events)
        self.controls = 0
        self.late_cycles = 0
        self.max_lateness_s = 0.0
        self.saturated_cycles = 0
        self.first_cycle: int | None = None
        self._rate_mark: tuple[float, int] | None = None
        self.rate_hz: float | None = None
        """Control samples per second of real time; None until two updates measured it."""
        self.controller_left = False

    def on_control(self, payload: bytes) -> None:
        s = _control.decode(payload)
        with self._lock:
            self.control = s
            self.controls += 1
            if self.first_cycle is None:
                self.first_cycle = s.cycle
            self.max_lateness_s = max(self.max_lateness_s, s.lateness_s)
            if s.lateness_s > self.late_threshold_s:
                self.late_cycles += 1
            if any(s.saturated):
                self.saturated_cycles += 1

    def on_drives(self, payload: bytes) -> None:
        s = _drives.decode(payload)
        with self._lock:
            self.drives = s

    def on_truth(self, payload: bytes) -> None:
        s = _truth.decode(payload)
        with self._lock:
            self.truth = s

    def on_event(self, payload: bytes) -> None:
        s = _event.decode(payload)
        with self._lock:
            self.events.append(s)

    def update_rate(self, now_s: float | None = None) -> None:
        """Control samples per second of real time since the last call."""
        now = time.monotonic() if now_s is None else now_s
        with self._lock:
            if self._rate_mark is not None and now > self._rate_mark[0]:
                self.rate_hz = (self.controls - self._rate_mark[1]) / (now - self._rate_mark[0])
            self._rate_mark = (now, self.controls)

    def snapshot(self) -> dict[str, Any]:
        """Everything shown, as plain JSON-able data."""
        with self._lock:
            c, d, t = self.control, self.drives, self.truth
            out: dict[str, Any] = {
                "controls": self.controls,
                "rate_hz": None if self.rate_hz is None else round(self.rate_hz, 1),
                "late_cycles": self.late_cycles,
                "max_lateness_s": self.max_lateness_s,
                "saturated_cycles": self.saturated_cycles,
                "control": msgspec.to_builtins(c) if c is not None else None,
                "drives": msgspec.to_builtins(d) if d is not None else None,
                "truth": msgspec.to_builtins(t) if t is not None else None,
                "events": [msgspec.to_builtins(e) for e in self.events],
            }
        if c is not None:
            out["tracking_error_m"] = [a - b for a, b in zip(c.x_m, c.x_r_m, strict=True)]
        return out


def render(state: MonitorState, robot: str) -> Any:
    """The rich renderable of the current state."""
    from rich.console import Group
    from rich.markup import escape
    from rich.table import Table
    from rich.text import Text

    snap = state.snapshot()
    c: dict[str, Any] | None = snap["control"]
    d: dict[str, Any] | None = snap["drives"]
    t: dict[str, Any] | None = snap["truth"]
    parts: list[Any] = []
    head = Text(f"berthil monitor: robot {robot}  ", style="bold")
    if c is None:
        head.append("waiting for …/control", style="yellow")
    else:
        head.append(
            f"cycle {c['cycle']}  t {c['t_s']:.3f} s  state {c['state']}  "
            + ("rate n/a" if snap["rate_hz"] is None else f"{snap['rate_hz']:.0f} Hz")
            + f"  late cycles {snap['late_cycles']}"
            f" (max {snap['max_lateness_s'] * 1e3:.2f} ms)"
        )
    parts.append(head)
    if c is not None:
        names = state.joint_names or [f"joint {i}" for i in range(len(c["q_rad"]))]
        joints = Table(title="joints", expand=False)
        for col in (
            "joint",
            "q [deg]",
            "v [deg/s]",
            "τ meas [N·m]",
            "τ grav [N·m]",
            "I cmd [mA]",
            "I applied [mA]",
            "of limit",
        ):
            joints.add_column(escape(col), justify="left" if col == "joint" else "right")
        for i, name in enumerate(names):
            limit = c["current_limit_ma"][i] or 1.0
            frac = abs(c["current_ma"][i]) / limit
            style = "red" if c["saturated"][i] or frac >= 1.0 else ("yellow" if frac > 0.8 else "")
            joints.add_row(
                name,
                f"{c['q_rad'][i] * 57.29577951308232:+8.2f}",
                f"{c['v_rad_s'][i] * 57.29577951308232:+8.2f}",
                f"{c['tau_measured_n_m'][i]:+7.3f}",
                f"{c['tau_gravity_n_m'][i]:+7.3f}",
                f"{c['current_ma'][i]:+7.0f}",
                f"{c['applied_current_ma'][i]:+7.0f}",
                Text(f"{frac:6.1%}", style=style),
            )
        parts.append(joints)
        cart = Table(title="Cartesian (base frame)")
        for col in (
            "axis",
            "X [mm]",
            "X_r [mm]",
            "X_d [mm]",
            "X−X_r [mm]",
            "F_ext [N]",
            "F_ext truth [N]",
        ):
            cart.add_column(escape(col), justify="right")
        err = snap["tracking_error_m"]
        for k, axis in enumerate("xyz"):
            cart.add_row(
                axis,
                f"{c['x_m'][k] * 1e3:+8.2f}",
                f"{c['x_r_m'][k] * 1e3:+8.2f}",
                f"{c['x_d_m'][k] * 1e3:+8.2f}",
                f"{err[k] * 1e3:+7.2f}",
                f"{c['f_ext_n'][k]:+7.2f}",
                f"{t['external_force_n'][k]:+7.2f}" if t is not None else "-",
            )
        parts.append(cart)
        parts.append(
            Text(
                f"c {c['c']:.3f}  dz {c['dz']:.3f}  ‖f̂‖ {c['f_hat_norm']:.3g}  "
                f"‖Â‖ {c['a_hat_norm']:.3g}  ‖B̂‖ {c['b_hat_norm']:.3g}  ‖K̂‖ {c['k_hat_norm']:.3g}"
                f"  saturated cycles {snap['saturated_cycles']}"
            )
        )
    if d is not None:
        drives = Table(title=f"drives ({d['driver_state']}, {'ok' if d['ok'] else 'NOT ok'})")
        for col in (
            "node",
            "joint",
            "enabled",
            "fault",
            "limit",
            "fresh",
            "rejected",
            "missed",
            "heartbeat age [ms]",
            "EMCY",
        ):
            drives.add_column(escape(col), justify="right")
        for dr in d["drives"]:
            hb = dr["heartbeat_age_s"]
            drives.add_row(
                str(dr["node_id"]),
                dr["joint"],
                "yes" if dr["operation_enabled"] else Text("no", style="red"),
                Text("FAULT", style="red") if dr["fault"] else "-",
                Text("LIMIT", style="yellow") if dr["current_limit_active"] else "-",
                "yes" if dr["fresh"] else Text("held", style="yellow"),
                str(dr["rejected_total"]),
                str(dr["missed_cycles"]),
                "-" if hb is None else f"{hb * 1e3:.0f}",
                "-" if dr["last_emcy_code"] is None else f"0x{dr['last_emcy_code']:04X}",
            )
        parts.append(drives)
        if d["faults"]:
            parts.append(Text("faults: " + "; ".join(d["faults"]), style="red"))
    if snap["events"]:
        ev = Table(title="events")
        for col in ("t [s]", "kind", "name", "detail"):
            ev.add_column(col)
        for e in snap["events"]:
            ev.add_row(f"{e['t_s']:.3f}", e["kind"], e["name"], e["detail"])
        parts.append(ev)
    return Group(*parts)


__all__ = ["MonitorState", "render"]
