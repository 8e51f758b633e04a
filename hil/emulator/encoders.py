"""The motor encoders as devices: what each one outputs for a motor-shaft angle (rad).

* Absolute multi-turn encoder (read over RS232 at power-on): ``single_turn_bits`` counts per
  revolution, floored (the reading changes on each whole count), and a signed
  ``multi_turn_bits`` two's-complement turn counter that wraps like the device's register.
  The ER3A-C60's: 17-bit single-turn, 16-bit multi-turn.
* Incremental encoder with a wrapping up/down counter (read every cycle): ``counts_per_rev``
  quadrature counts per revolution (lines × 4), floored, plus an arbitrary ``offset`` (the
  counter's value at angle 0), modulo ``2**counter_bits``. The ER3A-C60's: 2500 lines × 4 =
  10 000 counts/rev, 32-bit counter.

Angle 0 is the encoders' zero; a positive angle counts up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class AbsoluteEncoder:
    """Multi-turn absolute encoder; :meth:`words` gives its (multi-turn, single-turn) registers."""

    single_turn_bits: int = 17
    multi_turn_bits: int = 16

    def __post_init__(self) -> None:
        if self.single_turn_bits < 1 or self.multi_turn_bits < 1:
            raise ValueError("single_turn_bits and multi_turn_bits must be >= 1")

    def words(self, shaft_angle_rad: float) -> tuple[int, int]:
        """(multi_turn: signed turns, wrapped to the register; single_turn: 0 .. 2**bits - 1)."""
        per_rev = 1 << self.single_turn_bits
        total = math.floor(shaft_angle_rad / (2 * math.pi) * per_rev)
        turns, single = divmod(total, per_rev)
        half = 1 << (self.multi_turn_bits - 1)
        return (turns + half) % (2 * half) - half, single


@dataclass(frozen=True)
class IncrementalEncoder:
    """Quadrature encoder and its wrapping counter; :meth:`count` gives the counter's value."""

    counts_per_rev: int = 10_000
    counter_bits: int = 32
    offset: int = 0
    _per_rad: float = field(init=False, repr=False, compare=False)
    _mod: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.counts_per_rev < 1 or self.counter_bits < 1:
            raise ValueError("counts_per_rev and counter_bits must be >= 1")
        object.__setattr__(self, "_per_rad", self.counts_per_rev / (2 * math.pi))
        object.__setattr__(self, "_mod", 1 << self.counter_bits)

    def count(self, shaft_angle_rad: float) -> int:
        """The counter (0 .. 2**counter_bits - 1) at this shaft angle."""
        return (self.offset + math.floor(shaft_angle_rad * self._per_rad)) % self._mod
