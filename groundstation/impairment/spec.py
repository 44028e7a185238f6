"""What `emulator.link.impairment` asks of the emulated Wi-Fi between the station and the bridges: a spec, parsed.

A spec is either a named profile or comma-separated terms (docs/link.md has what each models and how faithfully
the emulator plays it)::

    loss=5%                  each IP packet dropped at random with this probability, each direction (kernel: nft)
    delay=20ms               added one-way, each direction (user-space relay; netem where the kernel has it)
    jitter=10ms              each chunk's delay drawn uniformly in delay +- jitter (never below 0, order kept)
    burst=50ms/2s            outages of 50 ms at random (Poisson), one per 2 s on average (every packet dropped)
    blackout=200ms@5s        one outage of 200 ms, 5 s after the flight starts (the term may be repeated)

Pure and numpy-free: the config (groundstation/config.py) validates a spec with it, the emulator's link (emulator/link_net.py)
plays it, the tests and tools/bench_link.py name the profiles.
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass, field

# name -> (spec, what it models): the documentation of each profile is here, next to its numbers.
PROFILES: dict[str, tuple[str, str]] = {
    "wifi-good": ("loss=0.5%,delay=2ms,jitter=1ms",
                  "a quiet 5 GHz channel a few metres from the access point: rare single losses, ~2 ms each way"),
    "wifi-busy": ("loss=3%,delay=5ms,jitter=5ms,burst=30ms/5s",
                  "a shared lab channel (laptops streaming, other blimps): losses, 0-10 ms of queueing, short "
                  "bursts from contention"),
    "wifi-bad": ("loss=10%,delay=10ms,jitter=20ms,burst=100ms/3s",
                 "the far end of the room through a wall or a crowded 2.4 GHz band: heavy loss, tens of ms of "
                 "jitter, bursts of a tenth of a second"),
    "blackout-200ms": ("blackout=200ms@5s",
                       "a roaming hand-over or a microwave oven: nothing passes for 200 ms, shorter than the "
                       "bridge's 0.25 s command timeout"),
    "blackout-1s": ("blackout=1s@5s",
                    "the access point restarts or the blimp flies behind a pillar: nothing passes for 1 s, longer "
                    "than every timeout (the bridge zeroes the fans)"),
}

_DURATION = re.compile(r"^(\d+(?:\.\d+)?)(ms|s)$")
_PERCENT = re.compile(r"^(\d+(?:\.\d+)?)%$")


class ImpairmentError(ValueError):
    """A spec that does not parse: the message says which term and what was expected."""


@dataclass(frozen=True)
class Outage:
    """Nothing passes in either direction from `start_s` (after the schedule's start) for `duration_s`."""

    start_s: float
    duration_s: float

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class Impairment:
    """A parsed spec (`parse_impairment`); `spec` is the text it came from (a profile's own spec for a name)."""

    spec: str
    loss: float = 0.0  # probability per packet, each direction
    delay_s: float = 0.0
    jitter_s: float = 0.0
    burst_s: float = 0.0  # the length of one random burst outage
    burst_every_s: float = 0.0  # their mean spacing (0: no bursts)
    blackouts: tuple[Outage, ...] = field(default_factory=tuple)

    @property
    def needs_relay(self) -> bool:
        """Delay or jitter: a user-space relay (this kernel has no netem)."""
        return self.delay_s > 0 or self.jitter_s > 0

    def outages(self, horizon_s: float, seed: int = 0) -> list[Outage]:
        """Every outage within `horizon_s` of the schedule's start, in order: the blackouts, and the random bursts
        (a Poisson process of rate 1/burst_every_s, drawn from `seed`: the same seed, the same bursts)."""
        out = [o for o in self.blackouts if o.start_s < horizon_s]
        if self.burst_every_s > 0:
            rng = random.Random(seed)
            t = rng.expovariate(1.0 / self.burst_every_s)
            while t < horizon_s:
                out.append(Outage(t, self.burst_s))
                t += self.burst_s + rng.expovariate(1.0 / self.burst_every_s)
        return sorted(out, key=lambda o: o.start_s)

    def describe(self) -> str:
        parts = []
        if self.loss:
            parts.append(f"{self.loss * 100:g} % loss")
        if self.delay_s or self.jitter_s:
            parts.append(f"{self.delay_s * 1e3:g} +- {self.jitter_s * 1e3:g} ms delay")
        if self.burst_every_s:
            parts.append(f"{self.burst_s * 1e3:g} ms bursts every {self.burst_every_s:g} s")
        parts += [f"a {o.duration_s * 1e3:g} ms blackout at {o.start_s:g} s" for o in self.blackouts]
        return ", ".join(parts) or "none"


def _duration(term: str, text: str) -> float:
    m = _DURATION.match(text.strip())
    if m is None:
        raise ImpairmentError(f"{term}: expected a duration such as 20ms or 1.5s, got {text!r}")
    return float(m.group(1)) * (1e-3 if m.group(2) == "ms" else 1.0)


def _term(fields: dict, key: str, value: str) -> None:
    if key == "loss":
        m = _PERCENT.match(value.strip())
        if m is None or float(m.group(1)) >= 100:
            raise ImpairmentError(f"loss: expected a percentage below 100 such as 5%, got {value!r}")
        fields["loss"] = float(m.group(1)) / 100
    elif key in ("delay", "jitter"):
        fields[f"{key}_s"] = _duration(key, value)
    elif key == "burst":
        length, sep, every = value.partition("/")
        if not sep:
            raise ImpairmentError(f"burst: expected LENGTH/EVERY such as 50ms/2s, got {value!r}")
        fields["burst_s"], fields["burst_every_s"] = _duration("burst", length), _duration("burst", every)
        if fields["burst_s"] <= 0 or fields["burst_every_s"] <= 0:
            raise ImpairmentError(f"burst: expected a length and a spacing above 0, got {value!r}")
    elif key == "blackout":
        length, sep, start = value.partition("@")
        if not sep:
            raise ImpairmentError(f"blackout: expected LENGTH@START such as 200ms@5s, got {value!r}")
        outage = Outage(_duration("blackout", start), _duration("blackout", length))
        if outage.duration_s <= 0:
            raise ImpairmentError(f"blackout: expected a length above 0, got {value!r}")
        fields.setdefault("blackouts", []).append(outage)
    else:
        raise ImpairmentError(f"unknown term {key!r}: expected loss, delay, jitter, burst or blackout, "
                              f"or one of the profiles {', '.join(PROFILES)}")


def parse_impairment(text: str) -> Impairment:
    """A profile's name or a spec of terms (module docstring) -> `Impairment`; `ImpairmentError` says what is wrong."""
    text = text.strip()
    spec = PROFILES[text][0] if text in PROFILES else text
    if not spec:
        raise ImpairmentError("expected a profile or terms such as loss=5%,delay=20ms, got an empty text")
    fields: dict = {}
    seen: set[str] = set()
    for raw in spec.split(","):
        key, sep, value = raw.partition("=")
        if not sep:
            raise ImpairmentError(f"expected KEY=VALUE terms or one of the profiles {', '.join(PROFILES)}, "
                                  f"got {raw.strip()!r}")
        key = key.strip()
        if key in seen and key != "blackout":
            raise ImpairmentError(f"{key}: given twice")
        seen.add(key)
        _term(fields, key, value)
    if fields.get("jitter_s", 0.0) > 0 and "delay_s" not in fields:
        fields["delay_s"] = fields["jitter_s"]  # jitter alone: centred where no delay goes below zero
    blackouts = tuple(sorted(fields.pop("blackouts", []), key=lambda o: o.start_s))
    return Impairment(spec=spec, blackouts=blackouts, **fields)
