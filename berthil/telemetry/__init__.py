"""Live telemetry over Zenoh: the key space, its schemas, the loop-side publisher.

Import :class:`~berthil.telemetry.facade.Telemetry` from ``berthil.telemetry.facade``;
``berthil.telemetry.schemas`` and ``keys`` are pure (msgspec only).
"""
