"""Graph tools: adjacency, follower Laplacian L̄, pinning B, reachability and components."""

from __future__ import annotations

import numpy as np
import pytest

from hil.control import graph as gr

NAMES = ["F1", "F2", "F3", "L"]
A_PAPER = [[0, 1, 0, 1], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]]
F, LEAD = [0, 1, 2], 3


def test_paper_matrices():
    A = gr.adjacency_from_matrix(A_PAPER, NAMES)
    np.testing.assert_array_equal(gr.follower_laplacian(A, F),
                                  [[1, -1, 0], [-1, 1, 0], [0, 0, 0]])
    np.testing.assert_array_equal(np.diag(gr.pinning(A, F, [LEAD])[:, 0]),
                                  np.diag([1, 0, 1]))
    np.testing.assert_array_equal(gr.laplacian(A),
                                  [[2, -1, 0, -1], [-1, 1, 0, 0], [0, 0, 1, -1], [0, 0, 0, 0]])
    assert gr.has_spanning_tree_from(A, LEAD)
    assert not gr.has_spanning_tree_from(A, 0)
    M = gr.pinned_laplacian(A, F, LEAD)
    assert abs(np.linalg.det(M)) > 0.5
    gr.check_leader_follower(A, F, [LEAD], NAMES)   # accepted
    assert gr.follower_components(A, F) == [[0, 1], [2]]


def test_edges_equal_matrix():
    edges = [("F2", "F1"), ("L", "F1"), ("F1", "F2"), ("L", "F3")]
    np.testing.assert_array_equal(gr.adjacency_from_edges(NAMES, edges),
                                  gr.adjacency_from_matrix(A_PAPER))
    A = gr.adjacency_from_edges(NAMES, [("L", "F1", 0.5)])
    assert A[0, 3] == 0.5


def test_no_spanning_tree_is_rejected_naming_followers():
    A = gr.adjacency_from_matrix([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]])
    assert gr.unreachable_followers(A, F, [LEAD]) == [0, 1]
    with pytest.raises(ValueError, match=r"F1, F2 have no path from L"):
        gr.check_leader_follower(A, F, [LEAD], NAMES)
    # and L̄ + B is then singular
    assert abs(np.linalg.det(gr.pinned_laplacian(A, F, LEAD))) < 1e-12


def test_listening_leader_is_rejected():
    A = gr.adjacency_from_matrix([[0, 1, 0, 1], [1, 0, 0, 0], [0, 0, 0, 1], [1, 0, 0, 0]])
    with pytest.raises(ValueError, match="only transmit.*F1"):
        gr.check_leader_follower(A, F, [LEAD], NAMES)


def test_chain_reachability_through_followers():
    # L -> F1 -> F2 -> F3: a spanning tree with only one pinned follower
    A = gr.adjacency_from_edges(NAMES, [("L", "F1"), ("F1", "F2"), ("F2", "F3")])
    gr.check_leader_follower(A, F, [LEAD], NAMES)
    assert gr.follower_components(A, F) == [[0, 1, 2]]
    # directed: F3 -> F2 does not make F3 reachable
    A2 = gr.adjacency_from_edges(NAMES, [("L", "F1"), ("F1", "F2"), ("F3", "F2")])
    assert gr.unreachable_followers(A2, F, [LEAD]) == [2]


def test_multi_leader_reachability():
    names = ["L1", "L2", "F1", "F2", "F3"]
    A = gr.adjacency_from_edges(names, [("L1", "F1"), ("F1", "F2"), ("F2", "F1")])
    assert gr.unreachable_followers(A, [2, 3, 4], [0, 1]) == [4]
    assert gr.pinning(A, [2, 3, 4], [0, 1]).shape == (3, 2)


@pytest.mark.parametrize("rows, msg", [
    ([[0, 1], [1, 0], [0, 0]], "square"),
    ([[0, -1], [1, 0]], "negative"),
    ([[1, 0], [1, 0]], "self-loop"),
    ([[0, float("nan")], [1, 0]], "non-finite"),
    ("abc", "list of rows"),
])
def test_bad_matrices(rows, msg):
    with pytest.raises(ValueError, match=msg):
        gr.adjacency_from_matrix(rows)


def test_bad_edges():
    with pytest.raises(ValueError, match="unknown robot 'X'"):
        gr.adjacency_from_edges(NAMES, [("X", "F1")])
    with pytest.raises(ValueError, match="twice"):
        gr.adjacency_from_edges(NAMES, [("L", "F1"), ("L", "F1")])
    with pytest.raises(ValueError, match="self-loop"):
        gr.adjacency_from_edges(NAMES, [("F1", "F1")])
    with pytest.raises(ValueError, match="rows but there are"):
        gr.adjacency_from_matrix(A_PAPER, NAMES[:3])
