"""An emulated gondola (motor board and BNO055 on ptys) whose motor packets are kept with the time each arrived,
and the polling wait the bridge tests use: shared by the bridge's unit tests and the end-to-end ones."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import MotorPacket, PacketEncoder
from groundstation.config import SystemConfig
from groundstation.emulator.gondola import Gondola

ZERO_BYTES = bytes(PacketEncoder().zero_packet)


def packet_bytes(wrench: Sequence[float]) -> bytes:
    """The motor-board packet the bridge writes for `wrench`."""
    return PacketEncoder().encode(Mixer().duties(wrench))


def poll(predicate: Callable[[], object], timeout_s: float = 2.0, interval_s: float = 0.002) -> bool:
    """True as soon as `predicate()` is; after `timeout_s`, its last answer (so a late truth still counts)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return bool(predicate())


class RecordingGondola:
    """A started `Gondola` (ideal realism unless told) under `link_dir`; `close()` it."""

    def __init__(self, link_dir: Path, **gondola_options: Any) -> None:
        self.packets: list[tuple[float, MotorPacket]] = []  # (monotonic time, packet) as the board took them
        self._lock = threading.Lock()
        gondola_options.setdefault("realism", "ideal")
        self.gondola = Gondola(SystemConfig(), link_dir=link_dir, on_packet=self._on_packet, **gondola_options)
        self.gondola.start()

    def _on_packet(self, _t: float, packet: MotorPacket) -> None:
        with self._lock:
            self.packets.append((time.monotonic(), packet))

    def last_packet(self) -> MotorPacket | None:
        with self._lock:
            return self.packets[-1][1] if self.packets else None

    def since(self, t: float) -> list[tuple[float, MotorPacket]]:
        with self._lock:
            return [(ts, p) for ts, p in self.packets if ts >= t]

    def last_bytes(self) -> bytes | None:
        last = self.last_packet()
        return None if last is None else last.to_bytes()

    def bytes_since(self, t: float) -> list[tuple[float, bytes]]:
        return [(ts, p.to_bytes()) for ts, p in self.since(t)]

    def kinds_since(self, t: float) -> set[bytes]:
        """The different packets since `t` ({ZERO_BYTES} when only zeros were written)."""
        return {p for _, p in self.bytes_since(t)}

    def wait_packet(self, packet: bytes, timeout_s: float) -> bool:
        """True once the last packet the board took is `packet`."""
        return poll(lambda: self.last_bytes() == packet, timeout_s)

    def close(self) -> None:
        self.gondola.close()
