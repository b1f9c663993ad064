"""Partitions, consensus and the Fowlkes-Mallows measure: properties and an independent check."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import fowlkes_mallows_score

from core.segmentation.baselines import pairwise, rigid
from core.segmentation.crp import log_prior, sample_prior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.partitions import (
    canonical,
    coassignment,
    enumerate_partitions,
    majority_components,
)
from core.segmentation.quality import fowlkes_mallows

labels_st = st.lists(st.integers(0, 5), min_size=1, max_size=12)


@given(labels_st)
def test_canonical_is_a_relabelling_invariant_partition(labels):
    lab = np.array(labels)
    c = canonical(lab)
    # a partition: labels 0..K-1, numbered in order of first appearance
    assert c[0] == 0
    assert set(c.tolist()) == set(range(c.max() + 1))
    assert all(c[i] <= c[:i].max(initial=-1) + 1 for i in range(len(c)))
    # same pairs together as the input, and invariant under relabelling
    assert np.array_equal(c[:, None] == c[None], lab[:, None] == lab[None])
    perm = np.random.default_rng(len(labels)).permutation(6)
    assert np.array_equal(canonical(perm[lab]), c)


@given(st.lists(labels_st.filter(lambda x: len(x) == 7), min_size=1, max_size=9))
def test_majority_pairs_lie_inside_one_consensus_object(samples):
    co = coassignment(np.array(samples))
    cons = majority_components(co)
    i, j = np.nonzero(co > 0.5)
    assert np.all(cons[i] == cons[j])
    assert np.allclose(co, co.T) and np.allclose(np.diag(co), 1.0)


@settings(max_examples=200)
@given(st.lists(st.integers(0, 3), min_size=2, max_size=10),
       st.lists(st.integers(0, 3), min_size=2, max_size=10))
def test_fowlkes_mallows_agrees_with_scikit_learn(pred, truth):
    n = min(len(pred), len(truth))
    pred, truth = np.array(pred[:n]), truth[:n]
    co = (pred[:, None] == pred[None]).astype(float)
    ours = fowlkes_mallows(co, truth)
    assert np.isclose(ours, fowlkes_mallows_score(truth, pred))


def test_fowlkes_mallows_uses_the_majority_rule_and_skips_unlabelled():
    co = np.array([[1, 0.6, 0.4], [0.6, 1, 0.5], [0.4, 0.5, 1]])
    assert fowlkes_mallows(co, [0, 0, 1]) == 1.0  # only the 0-1 pair is a majority pair
    assert np.isclose(fowlkes_mallows(co, [0, 0, 0]), np.sqrt(1 / 3))
    assert fowlkes_mallows(co, [0, None, 0]) == 0.0  # pair 0-2 is not a majority pair
    assert fowlkes_mallows(co, [0, 0, 1], mask=np.array([True, False, True])) == 0.0


def test_enumeration_counts_are_bell_numbers_and_crp_normalises():
    bell = [1, 1, 2, 5, 15, 52, 203]
    for n in range(1, 7):
        parts = list(enumerate_partitions(n))
        assert len(parts) == bell[n]
        assert np.isclose(sum(np.exp(log_prior(p, 1.3)) for p in parts), 1.0)


def test_crp_prior_sampling_matches_its_density():
    rng = np.random.default_rng(0)
    draws = np.array([canonical(sample_prior(4, 1.0, rng)) for _ in range(20000)])
    uniq, counts = np.unique(draws, axis=0, return_counts=True)
    for row, c in zip(uniq, counts, strict=True):
        assert abs(c / 20000 - np.exp(log_prior(row, 1.0))) < 0.015


def test_baselines_follow_design_rules():
    empty = InteractionLog(3, np.zeros(0, np.int64), np.zeros((0, 3), np.int8))
    assert np.array_equal(pairwise(empty), np.eye(3))  # no data: all apart
    assert np.array_equal(rigid(empty), np.ones((3, 3)))  # no data: all together
    log = InteractionLog(3, np.array([0, 0, 1]),
                         np.array([[1, 1, 0], [1, 0, -1], [1, 1, 1]], np.int8))
    # 0-1: together twice, apart once -> pairwise together; rigid apart (one separate move)
    assert pairwise(log)[0, 1] == 1 and rigid(log)[0, 1] == 0
    # 0-2: step 1 has 2 unseen (does not count); together once, apart once -> pairwise apart
    assert pairwise(log)[0, 2] == 0 and rigid(log)[0, 2] == 0
