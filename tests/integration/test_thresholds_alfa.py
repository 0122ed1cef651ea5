"""A threshold set from nine shared ALFA flights holds on a flight it was not set on: the tail's
fitted shape is raised by its standard error (identification.thresholds), since a shape fitted
from some tens of blocks may come out lighter than the aircraft's."""

from __future__ import annotations

import pytest

from tests.integration._replay_support import fold_replay, held_out_fold

pytestmark = pytest.mark.slow  # identified on 9 ALFA flights

# the fold of `score --leave-out 8 --folds 12 --seed 3` that holds 10-18-11-04 out with seven
# others: identified on the other nine
GUMBEL_FOLD = (
    "10-18-11-04-35_engine_failure_with_emr",
    "07-18-15-53-31_1_engine_failure",
    "09-11-11-56-30_engine_failure",
    "09-11-14-16-55_no_failure",
    "09-11-15-05-11_1_elevator_failure",
    "09-11-17-27-13_2_both_ailerons_failure",
    "10-05-15-52-12_1_no_failure",
    "10-05-15-55-10_engine_failure_with_emr",
)


def test_a_response_tail_fitted_as_gumbel_from_38_blocks_holds_on_the_next_flight(
    tmp_path_factory,
):
    """That fold fits the response test on p a tail shape of 0 from its 38 blocks (the other
    folds of the draw 0.10-0.26) and, with the fitted shape alone, a threshold 1.8 times the
    largest value it saw, which the held-out flight crossed (1.15 of it) rolling into a 43 deg
    bank at 17.5 s. With the shape's standard error nothing is raised before the engine fails
    at 101.3 s, and the failure is found and named."""
    path, truth, doc = held_out_fold(tmp_path_factory, *GUMBEL_FOLD)
    fit = doc["fit"]["response_p"]
    assert fit["response_tail_shape_fitted"] == pytest.approx(0.0, abs=1e-6)  # at the bound
    assert fit["response_tail_shape"] > 0.1
    before, named = fold_replay(tmp_path_factory, doc, path, truth)
    assert before == []
    assert named[:1] == ["throttle"], named
