"""Per-step random streams: the same draws as ``np.random.default_rng([seed, step + 1, tag])``."""

import pickle
import threading

import numpy as np
import pytest

from cict_jax.sim import streams


def test_seed_sequence_words_equal_numpy_seed_sequence():
    rng = np.random.default_rng(0)
    entropy = rng.integers(0, 2**32, (300, 3), dtype=np.uint64).astype(np.uint32)
    entropy[:3] = [[0, 0, 0], [2**32 - 1] * 3, [5, 1, 0]]
    ours = streams.seed_sequence_words(entropy, 8)
    ref = np.stack([np.random.SeedSequence(e).generate_state(8, np.uint32) for e in entropy])
    np.testing.assert_array_equal(ours, ref)
    two = np.array([[7, 9]], np.uint32)  # fewer entropy words than the pool
    np.testing.assert_array_equal(streams.seed_sequence_words(two, 4)[0],
                                  np.random.SeedSequence(two[0]).generate_state(4, np.uint32))
    with pytest.raises(ValueError, match="entropy"):
        streams.seed_sequence_words(np.zeros((2, 5), np.uint32), 4)


def test_pcg64_state_equals_numpy_seeding():
    for entropy in ([0, 0, 0], [3, 8, 1], [2**32 - 1, 12, 6]):
        words = np.random.SeedSequence(entropy).generate_state(4, np.uint64).tolist()
        state = np.random.PCG64(np.random.SeedSequence(entropy)).state["state"]
        assert streams.pcg64_state(tuple(words)) == (state["state"], state["inc"])


@pytest.mark.parametrize("seed", [0, 11, 2**32 - 1, 2**40 + 3])
def test_generators_draw_the_seeded_streams(seed):
    for tag in (1, 4):
        stream = streams.StepStreams(seed, tag, block=16)
        # Both sides of block edges, backwards, the reset's -1 and the top of the word range.
        for step_index in (-1, 0, 14, 15, 16, 40, 3, 2**32 - 40, 2**32 - 2):
            ref = np.random.default_rng([seed, step_index + 1, tag])
            g = stream.generator(step_index)
            assert g.normal() == ref.normal()
            np.testing.assert_array_equal(g.integers(0, 7, 5), ref.integers(0, 7, 5))
            assert g.choice([4, 5, 6]) == ref.choice([4, 5, 6])
            np.testing.assert_array_equal(g.random(3), ref.random(3))


def test_streams_pickle_and_keep_one_generator_per_thread():
    stream = streams.StepStreams(5, 2)
    copy = pickle.loads(pickle.dumps(stream))
    assert copy.generator(9).random() == np.random.default_rng([5, 10, 2]).random()
    seen = []
    # Both threads hold their generator at once: a finished thread's ident (and its
    # generator's id) may be reused by the next one.
    together = threading.Barrier(2)

    def draw():
        first = stream.generator(3)
        together.wait(timeout=10)
        seen.append((first, stream.generator(4)))

    workers = [threading.Thread(target=draw) for _ in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert len(seen) == 2
    assert all(first is again for first, again in seen)  # reused within a thread
    assert seen[0][0] is not seen[1][0]  # not shared between threads
