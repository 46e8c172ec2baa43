"""Which stored images an update's augmented samples come from: a big store does not dilute the
example a failure just added, and a small store is drawn as evenly as before."""
import collections

import numpy as np

from models.config import DetectorConfig
from models.detector import FitConfig, fit_config_from, sample_order


def test_a_small_store_is_drawn_evenly_once_before_twice():
    order = sample_order([3, 1, 2, 7, 5], 128, np.random.default_rng(0), recent_images=4, recent_views=16)
    counts = collections.Counter(order)
    assert sorted(counts) == [0, 1, 2, 3, 4] and max(counts.values()) - min(counts.values()) <= 1
    # the same draw as the plain cycle over a permutation
    plain = np.random.default_rng(0).permutation(5)
    assert order == [int(plain[i % 5]) for i in range(128)]


def test_in_a_big_store_the_newest_images_are_drawn_recent_views_times_each():
    rng = np.random.default_rng(1)
    ids = [int(i) for i in rng.permutation(np.arange(1, 101))]       # store order need not be id order
    order = sample_order(ids, 128, np.random.default_rng(0), recent_images=4, recent_views=16)
    counts = collections.Counter(ids[j] for j in order)
    assert len(order) == 128
    assert [counts[i] for i in (97, 98, 99, 100)] == [16, 16, 16, 16]
    assert max(counts[i] for i in range(1, 97)) == 1                 # the older 96 share the other 64
    uniform = collections.Counter(ids[j] for j in sample_order(ids, 128, np.random.default_rng(0)))
    assert max(uniform[i] for i in (97, 98, 99, 100)) <= 2           # what the newest got before


def test_missions_weight_the_newest_images_and_the_plain_recipe_does_not():
    assert fit_config_from(DetectorConfig()).recent_views == 16
    assert FitConfig().recent_views == 0
