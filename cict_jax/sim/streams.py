"""Per-step random streams of a world, cheap to open.

The world draws step ``k``'s randomness for purpose ``tag`` from
``np.random.default_rng([seed, k + 1, tag])``: a PCG64 generator seeded through a
``SeedSequence``. Building those objects costs about 7 us, several times per step. This module
opens the same streams for less: NumPy's ``SeedSequence`` hash of the three words, vectorised
over a block of consecutive steps, gives the generator's 128-bit seed; PCG64's seeding (two
steps of its linear congruential generator) is done on Python integers; and the result is set
as the state of one reused generator. The draws are the same numbers bit for bit (tested
against ``default_rng``).

A generator returned by :meth:`StepStreams.generator` is reseeded by the next call for the
same stream in the same thread: draw from it before asking for another step.
"""

from __future__ import annotations

import threading

import numpy as np

_MASK32 = 0xFFFFFFFF
_MASK128 = (1 << 128) - 1
# numpy.random.SeedSequence's hash constants (pool of 4 words, 32-bit words).
_POOL_SIZE = 4
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_MULT_L, _MIX_MULT_R = 0xCA01F9DD, 0x4973F715
_XSHIFT = 16
_PCG64_MULTIPLIER = 0x2360ED051FC65DA44385DF649FCCF645


def _hash_constants(n: int, init: int, mult: int) -> list[tuple[int, int]]:
    """The (before, after) hash constant of each of ``n`` successive hash steps (they do not
    depend on the data)."""
    out, h = [], init
    for _ in range(n):
        after = (h * mult) & _MASK32
        out.append((h, after))
        h = after
    return out


def seed_sequence_words(entropy: np.ndarray, n_words: int) -> np.ndarray:
    """``SeedSequence(row).generate_state(n_words, np.uint32)`` for every row of ``entropy``.

    Args:
      entropy: (B, E) uint32, E <= 4 words of entropy per row (no spawn key).
      n_words: 32-bit words of state per row.
    Returns:
      (B, n_words) uint32.
    """
    entropy = np.asarray(entropy)
    if entropy.dtype != np.uint32 or entropy.ndim != 2 or entropy.shape[1] > _POOL_SIZE:
        raise ValueError(
            f"entropy: expected (B, E <= {_POOL_SIZE}) uint32, got {entropy.shape} {entropy.dtype}"
        )
    u32 = np.uint32
    constants = iter(_hash_constants(_POOL_SIZE * _POOL_SIZE, _INIT_A, _MULT_A))

    def hashmix(value):
        before, after = next(constants)
        value = (value ^ u32(before)) * u32(after)
        return value ^ (value >> u32(_XSHIFT))

    def mix(x, y):
        result = u32(_MIX_MULT_L) * x - u32(_MIX_MULT_R) * y
        return result ^ (result >> u32(_XSHIFT))

    rows, width = entropy.shape
    with np.errstate(over="ignore"):  # uint32 arithmetic wraps, as SeedSequence's
        pool = [
            hashmix(entropy[:, i] if i < width else np.zeros(rows, np.uint32))
            for i in range(_POOL_SIZE)
        ]
        for src in range(_POOL_SIZE):
            for dst in range(_POOL_SIZE):
                if src != dst:
                    pool[dst] = mix(pool[dst], hashmix(pool[src]))
        words = []
        for i, (before, after) in enumerate(_hash_constants(n_words, _INIT_B, _MULT_B)):
            value = (pool[i % _POOL_SIZE] ^ u32(before)) * u32(after)
            words.append(value ^ (value >> u32(_XSHIFT)))
    return np.stack(words, 1)


def pcg64_state(seed_words: tuple[int, int, int, int]) -> tuple[int, int]:
    """PCG64's (state, increment) after seeding with ``SeedSequence.generate_state(4,
    np.uint64)`` = ``seed_words``: initstate = words 0-1, initseq = words 2-3 (high first)."""
    initstate = (seed_words[0] << 64) | seed_words[1]
    inc = ((((seed_words[2] << 64) | seed_words[3]) << 1) | 1) & _MASK128
    state = (inc + initstate) & _MASK128  # 0 * multiplier + inc, then + initstate
    return (state * _PCG64_MULTIPLIER + inc) & _MASK128, inc


class StepStreams:
    """The generators ``np.random.default_rng([seed, step_index + 1, tag])`` of one world
    stream, for any step index >= -1 (seed and tag in [0, 2**32); other values are built the
    slow way).

    Args:
      seed: the world seed.
      tag: the stream (what the draws are for).
      block: steps whose seeds are hashed together.
    """

    def __init__(self, seed: int, tag: int, block: int = 256):
        self.seed = int(seed)
        self.tag = int(tag)
        self.block = int(block)
        self.fast = 0 <= self.seed <= _MASK32 and 0 <= self.tag <= _MASK32
        self._blocks: dict[int, list] = {}
        self._local = threading.local()

    def __getstate__(self) -> dict:  # picklable: the cache and the generators are rebuilt
        return {"seed": self.seed, "tag": self.tag, "block": self.block}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["seed"], state["tag"], state["block"])

    def _seed_words(self, word: int) -> tuple[int, int, int, int]:
        index, row = divmod(word, self.block)
        rows = self._blocks.get(index)
        if rows is None:
            first = index * self.block
            entropy = np.empty((self.block, 3), np.uint32)
            entropy[:, 0] = self.seed
            entropy[:, 1] = np.arange(first, first + self.block, dtype=np.uint64)
            entropy[:, 2] = self.tag
            words = seed_sequence_words(entropy, 8).astype(np.uint64)
            rows = (words[:, 0::2] | (words[:, 1::2] << np.uint64(32))).tolist()
            if len(self._blocks) >= 2:  # steps advance: keep the current and last block
                self._blocks.pop(next(iter(self._blocks)))
            self._blocks[index] = rows
        return rows[row]

    def generator(self, step_index: int) -> np.random.Generator:
        """The stream's generator at ``step_index``, ready to draw (see the module note)."""
        word = int(step_index) + 1
        if not (self.fast and 0 <= word <= _MASK32 - self.block):
            return np.random.default_rng([self.seed, word, self.tag])
        state, inc = pcg64_state(self._seed_words(word))
        generator = getattr(self._local, "generator", None)
        if generator is None:
            generator = self._local.generator = np.random.Generator(np.random.PCG64())
        generator.bit_generator.state = {
            "bit_generator": "PCG64",
            "state": {"state": state, "inc": inc},
            "has_uint32": 0,
            "uinteger": 0,
        }
        return generator
