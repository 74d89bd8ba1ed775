"""Open the CAN bus of the drives with python-can: one factory for every interface.

:func:`open_bus` turns a :class:`~berthil.config.schema.BusConfig` into a
``can.BusABC``:

* ``virtual`` (python-can's in-process bus; the tests and the lock-step
  emulator use it): every bus opened on the same channel in one process sees
  the others' frames.
* ``socketcan`` (``vcan0``, ``can0``): kept thin on purpose. python-can opens a
  raw ``AF_CAN`` socket on the named interface and installs the filters below
  in the kernel (``CAN_RAW_FILTER``), so unrelated traffic never reaches
  Python. The bit rate is **not** set from here: the kernel owns it
  (``ip link set can0 type can bitrate 1000000``); ``bus.bitrate_bit_per_s``
  is still passed, python-can's socketcan backend ignores it. Machines without
  SocketCAN (no ``AF_CAN``, errno 97) get a :class:`BusError` at open.
* any other python-can interface (``pcan``, ``kvaser``, ``slcan``, ...): the
  name, channel and ``bitrate`` are passed through.

When ``bus.interface`` or ``bus.channel`` is null, python-can's own
configuration decides: :func:`resolve_bus_kwargs` calls
``can.util.load_config``, which reads, in this order, the values given,
``can.rc``, the environment (``CAN_INTERFACE``, ``CAN_CHANNEL``,
``CAN_BITRATE``, ``CAN_CONFIG``) and the config files (``~/can.conf``,
``/etc/can.conf``, ``~/.can``, ``~/.canrc``). Values set in berthil's config
win over all of these.

Filters (:mod:`berthil.bus.filters`): the master (``role="master"``, the drive
client) receives what the drives send (:func:`drive_to_master_filters`); the drive
side (``role="drive"``, the emulator) receives what the master sends, plus every
heartbeat (:func:`master_to_drive_filters`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal

import can

from berthil.bus.errors import BusError
from berthil.bus.filters import drive_to_master_filters, master_to_drive_filters
from berthil.bus.virtual import FastVirtualBus, Frame, FramesNotSent, frame_of
from berthil.config.schema import BusConfig
from berthil.protocol.busload import BusLoadReport, check, compute_bus_load

Role = Literal["master", "drive"]

_NO_INTERFACE = (
    "no interface: set bus.interface, or configure python-can"
    " (CAN_INTERFACE, can.rc, ~/can.conf or ~/.canrc)"
)


def resolve_bus_kwargs(
    cfg: BusConfig,
    *,
    receive_own_messages: bool = False,
    filters: bool = True,
    role: Role = "master",
) -> dict[str, Any]:
    """The keyword arguments :func:`open_bus` gives ``can.Bus`` (no bus is opened).

    ``interface`` and ``channel`` come from ``cfg`` when set, else from python-can's
    own configuration (``can.util.load_config``); either may stay ``None`` if no
    source names it.

    Raises:
        BusError: python-can does not know the interface name (operation ``"open"``).
    """
    given: dict[str, Any] = {"bitrate": cfg.bitrate_bit_per_s}
    if cfg.interface is not None:
        given["interface"] = cfg.interface
    if cfg.channel is not None:
        given["channel"] = cfg.channel
    try:
        kwargs: dict[str, Any] = dict(can.util.load_config(config=given))
    except (can.CanError, ValueError) as exc:
        reason = f"{type(exc).__name__}: {exc}"
        if cfg.interface is None:
            reason = f"{_NO_INTERFACE} ({reason})"
        raise BusError(given.get("interface"), given.get("channel"), "open", reason) from exc
    kwargs["receive_own_messages"] = receive_own_messages
    if not filters:
        kwargs["can_filters"] = None
    elif role == "master":
        kwargs["can_filters"] = drive_to_master_filters(cfg.node_ids)
    elif role == "drive":
        kwargs["can_filters"] = master_to_drive_filters(cfg.node_ids)
    else:
        raise ValueError(f"role must be 'master' or 'drive', got {role!r}")
    return kwargs


def open_bus(
    cfg: BusConfig,
    *,
    receive_own_messages: bool = False,
    filters: bool = True,
    role: Role = "master",
) -> can.BusABC:
    """Open the drives' CAN bus.

    Args:
        cfg: the ``bus:`` config.
        receive_own_messages: also receive the frames this bus sends.
        filters: install the filters of ``role`` (False: receive everything, e.g.
            a logger or a diagnostic tool).
        role: ``"master"`` (:func:`drive_to_master_filters`, the drive client) or
            ``"drive"`` (:func:`master_to_drive_filters`, the emulator's end of the bus).

    Returns:
        An open python-can bus; use it as a context manager (``with open_bus(cfg)
        as bus:``) or call ``bus.shutdown()``, which is safe to call twice.

    Raises:
        BusError: unknown interface, missing channel, or the backend failed to
            open (``can.CanError``, ``OSError`` such as errno 97 without AF_CAN,
            ``ValueError``, ``ImportError`` of a missing driver), naming interface
            and channel.
    """
    kwargs = resolve_bus_kwargs(
        cfg, receive_own_messages=receive_own_messages, filters=filters, role=role
    )
    interface = kwargs.get("interface")
    channel = kwargs.get("channel")
    if interface is None:  # defensive: load_config refuses a missing interface itself
        raise BusError(None, channel, "open", _NO_INTERFACE)
    try:
        if interface == "virtual":
            rest = {k: v for k, v in kwargs.items() if k != "interface"}
            bus: can.BusABC = FastVirtualBus(**rest)
            return bus
        return can.Bus(ignore_config=True, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(interface, channel, "open", f"{type(exc).__name__}: {exc}") from exc


FrameSender = Callable[[int, bytes], None]
"""Sends one classic data frame (11-bit COB-ID, data); raises ``can.CanError`` on failure."""


def frame_sender(bus: can.BusABC) -> FrameSender:
    """The cheapest way to send classic data frames on ``bus``.

    :class:`~berthil.bus.virtual.FastVirtualBus` sends them without building a message
    first (``send_frame``); any other bus gets ``bus.send(can.Message(...))``.
    """
    send_frame = getattr(bus, "send_frame", None)
    if callable(send_frame):
        return send_frame  # type: ignore[no-any-return]
    send = bus.send

    def send_message(cob_id: int, data: bytes) -> None:
        send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    return send_message


FrameBurstSender = Callable[[Sequence[int], Sequence[bytes]], None]
"""Sends classic data frames in order (COB-IDs, data: frame k is ``(cob_ids[k],
datas[k])``); raises :class:`~berthil.bus.virtual.FramesNotSent` at the first that fails
(its ``index``; the frames before it went out)."""


def frame_burst_sender(bus: can.BusABC) -> FrameBurstSender:
    """The cheapest way to send several classic data frames at once on ``bus``.

    :class:`~berthil.bus.virtual.FastVirtualBus` sends them in one call (``send_frames``:
    one time stamp, one route to the receivers); any other bus frame by frame through
    :func:`frame_sender` (:func:`one_by_one`).
    """
    send_frames = getattr(bus, "send_frames", None)
    if callable(send_frames):
        return send_frames  # type: ignore[no-any-return]
    return one_by_one(frame_sender(bus))


def one_by_one(send: FrameSender) -> FrameBurstSender:
    """A burst sender that hands each frame to ``send`` in turn and stops at the first
    failure (:class:`~berthil.bus.virtual.FramesNotSent` naming it)."""

    def send_each(cob_ids: Sequence[int], datas: Sequence[bytes]) -> None:
        for index, (cob_id, data) in enumerate(zip(cob_ids, datas, strict=True)):
            try:
                send(cob_id, data)
            except can.CanError as exc:
                raise FramesNotSent(index, exc) from exc

    return send_each


FrameReader = Callable[[float | None], Frame | None]
"""Receives one frame in the light form (:data:`~berthil.bus.virtual.Frame`), waiting up to
the timeout [s] (``None``: forever, ``0``: only what is queued) as ``bus.recv`` does;
raises ``can.CanError`` on failure."""


def frame_reader(bus: can.BusABC) -> FrameReader:
    """The cheapest way to receive frames from ``bus``, as :data:`Frame` tuples.

    :class:`~berthil.bus.virtual.FastVirtualBus` hands out its raw-lane frames as they
    are (``recv_frame``); any other bus gets ``bus.recv`` with each message turned into a
    :data:`Frame` (:func:`~berthil.bus.virtual.frame_of`).
    """
    recv_frame = getattr(bus, "recv_frame", None)
    if callable(recv_frame):
        return recv_frame  # type: ignore[no-any-return]
    recv = bus.recv

    def read(timeout_s: float | None) -> Frame | None:
        msg = recv(timeout_s)
        return None if msg is None else frame_of(msg)

    return read


FrameDrain = Callable[[], list[Frame]]
"""Receives every frame already queued (no waiting), in the light form, in bus order;
raises ``can.CanError`` on failure."""


def frame_drain(bus: can.BusABC) -> FrameDrain:
    """The cheapest way to take in everything ``bus`` has queued, as :data:`Frame` tuples.

    :class:`~berthil.bus.virtual.FastVirtualBus` hands its queue over in one call
    (``recv_frames``); any other bus gets :func:`frame_reader` with no wait until it
    returns nothing.
    """
    recv_frames = getattr(bus, "recv_frames", None)
    if callable(recv_frames):
        return recv_frames  # type: ignore[no-any-return]
    read = frame_reader(bus)

    def drain() -> list[Frame]:
        out: list[Frame] = []
        while (frame := read(0.0)) is not None:
            out.append(frame)
        return out

    return drain


def describe_bus(bus: can.BusABC) -> tuple[str | None, str | None]:
    """``(interface, channel)`` of an open bus, for error messages."""
    interface = type(bus).__module__.rsplit(".", 1)[-1] if bus is not None else None
    channel = getattr(bus, "channel_id", None) or getattr(bus, "channel", None)
    if not isinstance(channel, (str, int)):
        channel = getattr(bus, "channel_info", None)
    return interface, None if channel is None else str(channel)


#: Worst-case bus load above which a run is warned about [fraction of the bit rate].
BUS_LOAD_WARN_ABOVE = 0.50
#: Worst-case bus load above which a run is refused unless ``bus.accept_overload`` [fraction].
BUS_LOAD_REFUSE_ABOVE = 0.80


def configured_bus_load(cfg: BusConfig) -> tuple[BusLoadReport, list[str]]:
    """The bus load the ``bus:`` config asks for, and its warnings.

    Worst case includes bit stuffing (see :mod:`berthil.protocol.busload`).

    Raises:
        BusLoadError: worst-case load above 80 % and ``bus.accept_overload`` is false;
            the message shows the arithmetic.
    """
    report = compute_bus_load(
        n_drives=len(cfg.node_ids),
        control_rate_hz=cfg.control_rate_hz,
        bit_rate_bps=float(cfg.bitrate_bit_per_s),
        tpdo2_every_n_sync=cfg.tpdo2_every_n_syncs,
        heartbeat_period_s=cfg.heartbeat_producer_time_ms / 1000.0,
    )
    warnings = check(
        report,
        warn_above=BUS_LOAD_WARN_ABOVE,
        refuse_above=BUS_LOAD_REFUSE_ABOVE,
        accept_overload=cfg.accept_overload,
    )
    return report, warnings
