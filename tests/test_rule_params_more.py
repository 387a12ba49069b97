"""The second half of test_rule_params.py's cases, in a file of its own so that pytest-xdist
(``--dist loadfile``) can run the two halves side by side."""

import pytest
from test_rule_params import CASES, FIRST, built, check_case, edit_config  # noqa: F401 (its fixtures)

REST = CASES[len(FIRST):]


@pytest.mark.slow
@pytest.mark.parametrize("key, value, readers, expected", REST, ids=[c[0] for c in REST])
def test_changed_setting_reruns_its_stage_and_dependants(request, key, value, readers, expected):
    check_case(request.getfixturevalue("built"), request.getfixturevalue("edit_config"), key, value, readers, expected)
