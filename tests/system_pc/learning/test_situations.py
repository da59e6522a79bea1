"""The situation database: exact kNN (KD-tree + tail scan), online growth, capacity, persistence."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from system_pc.errors import ConfigError, KnowledgeError, LearningError, SituationCapacityError
from system_pc.learning.situation_kernels import nearest_scan, nearest_scan_reference
from system_pc.learning.situations import SituationConfig, SituationDatabase

coords = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


def points(
    dim: int, min_size: int = 1, max_size: int = 300
) -> st.SearchStrategy[list[list[float]]]:
    return st.lists(
        st.lists(coords, min_size=dim, max_size=dim), min_size=min_size, max_size=max_size
    )


def filled(pts: list[list[float]], **cfg: object) -> SituationDatabase:
    db = SituationDatabase(SituationConfig(dim=len(pts[0]), **cfg))  # type: ignore[arg-type]
    for p in pts:
        db.add(p)
    return db


@settings(max_examples=60, deadline=None)
@given(data=st.data(), dim=st.integers(1, 6), rebuild_min=st.integers(1, 40))
def test_query_finds_the_exact_nearest_and_sorts_distances(
    data: st.DataObject, dim: int, rebuild_min: int
) -> None:
    pts = data.draw(points(dim))
    q = data.draw(st.lists(coords, min_size=dim, max_size=dim))
    k = data.draw(st.integers(1, 12))
    db = filled(pts, rebuild_min=rebuild_min, rebuild_max=max(rebuild_min, 64))
    assert 0 <= db.n_indexed <= len(db)  # part in the tree, part in the scanned tail
    d, ids = db.query(q, k)
    brute = np.sqrt(((np.asarray(pts) - np.asarray(q)) ** 2).sum(axis=1))
    assert len(d) == min(k, len(pts))
    assert np.all(np.diff(d) >= 0)  # sorted
    np.testing.assert_allclose(d, np.sort(brute)[: len(d)], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(brute[ids], d, rtol=1e-9, atol=1e-9)  # ids and distances agree
    assert len(set(ids.tolist())) == len(ids)


@settings(max_examples=40, deadline=None)
@given(data=st.data(), radius=st.floats(0.1, 5.0))
def test_growth_adds_exactly_the_new_situations(data: st.DataObject, radius: float) -> None:
    pts = data.draw(points(3, max_size=120))
    db = SituationDatabase(SituationConfig(dim=3, new_radius=radius, rebuild_min=8))
    for p in pts:
        before = len(db)
        nearest = db.query(p, 1)[0]
        m = db.match(p, k=3)
        if before == 0 or nearest[0] > radius:
            assert m.created and m.state == before and len(db) == before + 1 and m.distance == 0.0
        else:
            assert not m.created and len(db) == before and m.distance == pytest.approx(nearest[0])
        assert m.neighbours[0][0] == m.state
        assert [n[1] for n in m.neighbours] == sorted(n[1] for n in m.neighbours)
    # every stored prototype is farther than the radius from every other one
    v = db.vectors
    if len(v) > 1:
        dist = np.sqrt(((v[:, None] - v[None]) ** 2).sum(-1)) + np.eye(len(v)) * 1e9
        assert dist.min() > radius - 1e-9


@settings(max_examples=30, deadline=None)
@given(data=st.data(), capacity=st.integers(1, 20))
def test_capacity_reuse_nearest_policy(data: st.DataObject, capacity: int) -> None:
    pts = data.draw(points(2, min_size=1, max_size=80))
    db = SituationDatabase(SituationConfig(dim=2, capacity=capacity, new_radius=0.0))
    for p in pts:
        m = db.match(p)
        assert len(db) <= capacity
        assert 0 <= m.state < len(db)
    if len(db) == capacity:
        n = db.n_capacity_refusals
        far = [1e6, 1e6]
        m = db.match(far)
        assert not m.created and db.n_capacity_refusals == n + 1  # mapped to its nearest, counted
        with pytest.raises(SituationCapacityError):
            db.add(far)


def test_capacity_raise_policy() -> None:
    db = SituationDatabase(SituationConfig(dim=1, capacity=2, new_radius=0.5, at_capacity="raise"))
    db.match([0.0])
    db.match([10.0])
    assert db.match([10.2]).state == 1  # close: no growth needed
    with pytest.raises(SituationCapacityError):
        db.match([20.0])


def test_no_growth_in_evaluation() -> None:
    db = SituationDatabase(SituationConfig(dim=1, new_radius=0.5))
    with pytest.raises(LearningError, match="empty"):
        db.match([1.0], grow=False)
    db.match([0.0])
    m = db.match([5.0], grow=False)
    assert not m.created and m.state == 0 and len(db) == 1


def test_tree_is_rebuilt_in_batches() -> None:
    db = SituationDatabase(
        SituationConfig(dim=2, rebuild_min=10, rebuild_fraction=0.5, rebuild_max=1000)
    )
    rng = np.random.default_rng(0)
    for p in rng.normal(size=(200, 2)):
        db.add(p)
    assert db.n_rebuilds < 20  # batches grow with the tree: far fewer rebuilds than insertions
    assert len(db) - db.n_indexed <= max(10, int(0.5 * db.n_indexed))
    db.rebuild()
    assert db.n_indexed == len(db)


def test_approximate_search_is_close() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(3000, 6))
    exact = filled(pts.tolist())
    approx = filled(pts.tolist(), eps=0.5)
    exact.rebuild()
    approx.rebuild()
    for q in rng.normal(size=(50, 6)):
        d0 = exact.query(q, 1)[0][0]
        d1 = approx.query(q, 1)[0][0]
        assert d0 <= d1 <= 1.5 * d0 + 1e-12


def test_actions_are_stored_with_the_situation() -> None:
    db = SituationDatabase(SituationConfig(dim=1, n_actions=11))
    s = db.match([0.0]).state
    db.record_action(s, 3)
    db.record_action(s, 3)
    db.record_action(s, 7)
    assert db.visits.tolist() == [3]
    assert db.action_counts[0, 3] == 2 and db.action_counts[0, 7] == 1
    assert db.last_action.tolist() == [7]
    with pytest.raises(LearningError):
        db.record_action(s, 11)
    with pytest.raises(LearningError):
        db.record_action(5, 0)


def test_round_trip_answers_the_same() -> None:
    rng = np.random.default_rng(2)
    db = SituationDatabase(SituationConfig(dim=3, new_radius=0.3))
    for p in rng.normal(size=(500, 3)):
        m = db.match(p)
        db.record_action(m.state, int(rng.integers(0, 11)))
    back = SituationDatabase.from_arrays(db.to_arrays(), db.config)
    assert len(back) == len(db) and back.n_indexed == len(back)
    np.testing.assert_array_equal(back.vectors, db.vectors)
    np.testing.assert_array_equal(back.action_counts, db.action_counts)
    for q in rng.normal(size=(20, 3)):
        a, b = db.query(q, 4), back.query(q, 4)
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_allclose(a[0], b[0])
    # and it keeps growing after a restore
    n = len(back)
    back.match([100.0, 100.0, 100.0])
    assert len(back) == n + 1


@pytest.mark.parametrize(
    "damage",
    [
        lambda a: a.pop("vectors"),
        lambda a: a.__setitem__("vectors", a["vectors"][:, :2]),
        lambda a: a.__setitem__("visits", -a["visits"] - 1),
        lambda a: a.__setitem__("last_action", a["last_action"] + 20),
        lambda a: a.__setitem__("meta", np.array([7, 3, 11, 1])),
        lambda a: a.__setitem__("vectors", np.full_like(a["vectors"], np.inf)),
    ],
)
def test_damaged_arrays_are_refused(damage) -> None:  # type: ignore[no-untyped-def]
    db = SituationDatabase(SituationConfig(dim=3))
    db.match([0.0, 0.0, 0.0])
    db.match([5.0, 5.0, 5.0])
    arrays = db.to_arrays()
    damage(arrays)
    with pytest.raises(KnowledgeError):
        SituationDatabase.from_arrays(arrays, db.config)


def test_foreign_configuration_is_refused() -> None:
    db = SituationDatabase(SituationConfig(dim=3))
    db.match([0.0, 0.0, 0.0])
    with pytest.raises(KnowledgeError, match="dim"):
        SituationDatabase.from_arrays(db.to_arrays(), SituationConfig(dim=4))


def test_bad_input_and_config() -> None:
    db = SituationDatabase(SituationConfig(dim=2))
    with pytest.raises(LearningError, match="2 values"):
        db.match([1.0])
    with pytest.raises(LearningError, match="NaN"):
        db.match([1.0, float("nan")])
    with pytest.raises(LearningError, match="numeric"):
        db.match(["a", "b"])
    with pytest.raises(ConfigError, match="at_capacity"):
        SituationConfig(dim=2, at_capacity="evict")
    with pytest.raises(ConfigError, match="dim"):
        SituationConfig(dim=0)
    with pytest.raises(ConfigError, match="unknown"):
        SituationConfig.from_mapping({"dim": 2, "radius": 1.0})
    assert db.query([0.0, 0.0], 3)[0].size == 0  # empty database: no neighbours


SCANS = pytest.mark.parametrize(
    "scan", [nearest_scan, nearest_scan_reference], ids=["kernel", "reference"]
)
"""The compiled tail scan and its numpy reference answer to the same contract."""


@SCANS
@settings(max_examples=60, deadline=None)
@given(data=st.data(), dim=st.integers(1, 5))
def test_the_tail_scan_sorts_by_distance_then_id(
    scan: Callable[..., int], data: st.DataObject, dim: int
) -> None:
    # small integer coordinates: many equal distances, where the lower id must come first
    pts = np.array(
        data.draw(
            st.lists(
                st.lists(st.integers(-3, 3), min_size=dim, max_size=dim), min_size=1, max_size=40
            )
        ),
        dtype=np.float64,
    )
    q = np.array(
        data.draw(st.lists(st.integers(-3, 3), min_size=dim, max_size=dim)), dtype=np.float64
    )
    start = data.draw(st.integers(0, len(pts) - 1))
    k = data.draw(st.integers(1, max(1, len(pts) - start - 1)))  # mostly fewer than the tail
    d, i = np.full(k, np.nan), np.full(k, -7, dtype=np.int64)
    n = scan(pts[start:], q, d, i)
    ids = np.arange(len(pts) - start)
    dist = np.sqrt(((pts[start:] - q) ** 2).sum(axis=1))
    order = np.lexsort((ids, dist))[:k]
    assert n == min(k, len(ids))
    np.testing.assert_array_equal(i[:n], ids[order])
    np.testing.assert_array_equal(d[:n], dist[order])


@SCANS
def test_equal_distances_at_the_kth_place_keep_the_lower_ids(scan: Callable[..., int]) -> None:
    # 20 situations on a circle around the query, all at distance 1: the first k ids win
    angles = np.linspace(0.0, 2.0 * np.pi, 20, endpoint=False)
    pts = np.column_stack([np.cos(angles), np.sin(angles)]).round(0)  # (+-1, 0) and (0, +-1) only
    for k in (1, 3, 7):
        d, i = np.empty(k), np.empty(k, dtype=np.int64)
        assert scan(pts, np.zeros(2), d, i) == k
        dist = np.hypot(pts[:, 0], pts[:, 1])
        np.testing.assert_array_equal(i, np.lexsort((np.arange(len(pts)), dist))[:k])
    pts = np.zeros((20, 3))  # every one at the same distance
    d, i = np.empty(3), np.empty(3, dtype=np.int64)
    assert scan(pts[4:], np.ones(3), d, i) == 3
    assert i.tolist() == [0, 1, 2]


@settings(max_examples=100, deadline=None)
@given(data=st.data(), dim=st.integers(1, 6), k=st.integers(1, 8))
def test_the_kernel_equals_its_reference_bit_for_bit(data: st.DataObject, dim: int, k: int) -> None:
    pts = np.array(data.draw(points(dim, max_size=60)), dtype=np.float64)
    q = np.array(data.draw(st.lists(coords, min_size=dim, max_size=dim)), dtype=np.float64)
    outs = []
    for scan in (nearest_scan, nearest_scan_reference):
        d, i = np.full(k, np.nan), np.full(k, -7, dtype=np.int64)
        outs.append((scan(pts, q, d, i), d.tobytes(), i.tobytes()))
    assert outs[0] == outs[1]


def test_a_strided_query_vector_is_accepted() -> None:
    db = filled([[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]])
    grid = np.array([[3.0, 9.0], [4.0, 9.0]])
    d, ids = db.query(grid[:, 0], 2)  # a column: a non-contiguous view
    assert ids.tolist() == [1, 2]
    assert db.match(grid[:, 0], 1, grow=False).state == 1


@SCANS
def test_the_tail_scan_refuses_arguments_that_do_not_fit(scan: Callable[..., int]) -> None:
    v, d, i = np.zeros((5, 3)), np.empty(4), np.empty(4, dtype=np.int64)
    assert scan(v, np.zeros(2), d, i) == -1  # query of another dimension
    assert scan(v, np.zeros(3), d, i[:3]) == -1  # outputs of different lengths
    assert scan(v, np.zeros(3), d[:0], i[:0]) == -1  # k = 0
    assert scan(v[:0], np.zeros(3), d, i) == 0  # no rows: none found
    assert scan(v, np.zeros(3), d, i) == 4
