import json

import pytest

from socialnav_moe.errors import InputError
from socialnav_moe.report import data_checks as DC
from socialnav_moe.report import dataset as D


def _vis(profile="tiny"):
    return {"profile": profile, "probe": "CNN",
            "facts": {"p1_side": {"accuracy": 0.97, "majority": 0.47, "beats_majority": True},
                      "p2_facing": {"accuracy": 0.6, "majority": 0.5, "beats_majority": False}}}


def _stated(profile="tiny", determinacy=True):
    doc = {"profile": profile, "sizes": {"val": 200, "train": 265},
           "rules_stated_only": {"val": {"exact": 0.962}, "train": {"exact": 0.981}},
           "classifier": {"train_265": {"facts_tree": {"exact": 0.89}, "bow_logreg": {"exact": 0.752},
                                        "majority": {"exact": 0.3}}}}
    if determinacy:
        doc["determinacy"] = {"ceiling": 0.968}
    return doc


def _write(tmp_path, name, doc):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_visibility_rows_carry_the_checks_own_verdict(tmp_path):
    rows = DC.visibility_rows(_vis(), tmp_path / "visibility.json")
    assert rows == [("p1_side", 0.97, 0.47, True), ("p2_facing", 0.6, 0.5, False)]


def test_stated_rows_name_the_sizes_and_leave_out_a_skipped_ceiling(tmp_path):
    rows = DC.stated_rows(_stated(), tmp_path / "stated_facts.json")
    assert rows[0] == ("planner's rules on the stated facts, 200 validation scenes", 0.962)
    assert [a for _, a in rows] == [0.962, 0.981, 0.968, 0.89, 0.752, 0.3]
    assert all("265" in n for n, _ in rows[3:])
    assert len(DC.stated_rows(_stated(determinacy=False), tmp_path / "s.json")) == 5


def test_section_shows_own_profile_and_names_the_other(tmp_path):
    vis = _write(tmp_path, "visibility.json", _vis())
    other = _write(tmp_path, "stated_facts.json", _stated(profile="smoke"))
    text = "\n".join(DC.section([vis, other], "tiny"))
    assert "| p1_side | 0.970 | 0.470 | yes |" in text and "| p2_facing | 0.600 | 0.500 | **no** |" in text
    assert "written for profile 'smoke', not 'tiny'" in text and "0.962" not in text


def test_a_wrong_file_is_one_clear_error(tmp_path):
    bad = _write(tmp_path, "visibility.json", {"profile": "tiny", "facts": {"p1_side": {"majority": 0.4}}})
    with pytest.raises(InputError, match="no accuracy"):
        DC.section([bad], "tiny")
    with pytest.raises(InputError, match="neither"):
        DC.section([_write(tmp_path, "x.json", {"a": 1})], "tiny")


def test_stats_markdown_ends_with_the_checks(tmp_path):
    stats = {"a": {"size": {"samples": 1}}}
    D.write_stats(stats, tmp_path / "s.md", tmp_path / "s.csv", ["## data checks", "", "row"])
    md = (tmp_path / "s.md").read_text()
    assert md.index("# Dataset statistics") < md.index("## data checks") and md.endswith("row")
    assert "data checks" not in (tmp_path / "s.csv").read_text()
