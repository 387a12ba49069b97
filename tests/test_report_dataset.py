from socialnav_moe.report import dataset as D


def _rec(direction, speed, norms, aug=None, answer="go"):
    meta = {"action": {"direction": direction, "speed": speed}, "norms": norms}
    if aug:
        meta["augmentation"] = aug
    conv = [{"from": "human", "value": "<image>\nWhat do you see?"}, {"from": "gpt", "value": "two people"},
            {"from": "human", "value": "What should the robot do next?"}, {"from": "gpt", "value": answer}]
    return {"id": "x", "image": "x.png", "conversations": conv, "meta": meta}


def test_split_stats_counts_by_hand():
    recs = [_rec("stop", "slow", ["yield_crossing"]),
            _rec("stop", "slow", ["yield_crossing", "proxemics"], aug="fog", answer="stop now please"),
            _rec("move forward", "fast", ["clear_path"])]
    st = D.split_stats(recs)
    assert st["size"]["samples"] == 3 and st["size"]["turns per dialogue"] == 2
    # answers: "two people" (2 words) and "go" (1) or "stop now please" (3)
    assert st["size"]["words per answer"] == (2 + 1 + 2 + 3 + 2 + 1) / 6
    # words per dialogue: questions "What do you see?" (4), "What should the robot do next?" (6)
    assert st["size"]["words per dialogue"] == ((4 + 2 + 6 + 1) * 2 + (4 + 2 + 6 + 3)) / 3
    assert st["direction"] == {"move forward": 1, "stop": 2}
    assert st["norm"] == {"clear_path": 1, "proxemics": 1, "yield_crossing": 2}
    assert st["augmentation"] == {"fog": 1, "none": 2}


def test_stats_tables_align_splits(tmp_path):
    stats = {"a": D.split_stats([_rec("stop", "slow", [])]),
             "b": D.split_stats([_rec("turn left", "moderate", ["proxemics"])])}
    D.write_stats(stats, tmp_path / "s.md", tmp_path / "s.csv")
    rows = (tmp_path / "s.csv").read_text().splitlines()
    assert rows[0] == "section,key,a,b"
    assert "direction,stop,1,0" in rows and "direction,turn left,0,1" in rows
    assert "norm,proxemics,0,1" in rows
    assert "| stop | 1 | 0 |" in (tmp_path / "s.md").read_text()
