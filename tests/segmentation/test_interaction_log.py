"""The interaction-log contract: round-trips and clear errors for malformed logs."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from core.segmentation.interaction_log import InteractionLog


def base():
    return {"format": "nudge.interaction-log/1", "n_parts": 3,
            "positions": [[0.1, 0.0, 0.02], [0.12, 0.0, 0.02], [0.4, 0.1, 0.03]],
            "born": [0, 0, 1],
            "steps": [{"action": 0, "observed": [1, 1, None]},
                      {"action": 2, "observed": [0, None, 1]}],
            "ground_truth": [0, 0, None], "provenance": {"seed": 3}}


def test_round_trip():
    log = InteractionLog.from_json(base())
    again = InteractionLog.from_json(json.loads(json.dumps(log.to_json())))
    assert again.to_json() == log.to_json()
    assert np.array_equal(again.observed, [[1, 1, -1], [0, -1, 1]])
    assert again.ground_truth == (0, 0, None)


@given(st.integers(1, 6), st.lists(st.tuples(st.integers(0, 5), st.lists(
    st.sampled_from([0, 1, None]), min_size=6, max_size=6)), max_size=5))
def test_round_trip_any_valid_log(n, steps):
    obj = {"format": "nudge.interaction-log/1", "n_parts": n,
           "steps": [{"action": a % n, "observed": o[:n]} for a, o in steps]}
    log = InteractionLog.from_json(obj)
    assert InteractionLog.from_json(log.to_json()).to_json() == log.to_json()


BAD = {
    "format": ("format", "nudge.interaction-log/2"),
    "n_parts": ("n_parts", 0),
    "n_parts_bool": ("n_parts", True),
    "positions": ("positions", [[0, 0, 0]]),
    "positions_nan": ("positions", [[0, 0, float("nan")]] * 3),
    "born": ("born", [0, -1, 0]),
    "truth": ("ground_truth", [0, 1]),
    "truth_type": ("ground_truth", [0, 1.5, 2]),
    "steps": ("steps", {"action": 0}),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_malformed_fields_are_refused(name):
    key, value = BAD[name]
    obj = base()
    obj[key] = value
    with pytest.raises(ValueError):
        InteractionLog.from_json(obj)


@pytest.mark.parametrize("step", [
    {"action": 3, "observed": [1, 1, None]},  # action out of range
    {"action": -1, "observed": [1, 1, None]},
    {"action": 0, "observed": [1, 1]},  # wrong length
    {"action": 0, "observed": [1, 2, None]},  # not 1/0/null
    {"action": "0", "observed": [1, 1, None]},
    {"action": 2, "observed": [1, 1, None]},  # part 2 pushed before it was born
    {"action": 0, "observed": [1, 1, 0]},  # part 2 seen before it was born
])
def test_malformed_steps_are_refused(step):
    obj = base()
    obj["steps"][0] = step
    with pytest.raises(ValueError):
        InteractionLog.from_json(obj)


def test_load_reports_bad_json_with_the_file_name(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        InteractionLog.load(p)
