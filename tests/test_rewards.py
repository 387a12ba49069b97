import math

import pytest

from socialnav_moe.train.rft.rewards import character_reward, hard_reward, normalize, ssr_reward

REF = "The robot should make a slight right turn at a slow speed."


def test_hard_reward_normalises_case_space_and_punctuation():
    got = hard_reward(["the robot should make a SLIGHT right turn,  at a slow speed",
                       "The robot should stop.", "", REF], [REF] * 4)
    assert got == [1.0, 0.0, 0.0, 1.0]
    assert normalize("  Stop!  Now. ") == "stop now"


def test_character_reward_by_hand():
    # C_ref = {a, b, c}; "aab" has {a, b}: 2/3; repeated characters count once.
    assert character_reward(["aab", "cccc", "", "xyz"], ["abc", "abc", "abc", "abc"]) == [
        pytest.approx(2 / 3), pytest.approx(1 / 3), 0.0, 0.0]
    # empty reference: max(1, 0) = 1 in the denominator
    assert character_reward(["abc"], [""]) == [0.0]
    assert character_reward(["Ab"], ["ab"]) == [0.5]  # case matters: C_y = {A, b}


def test_lengths_must_match():
    for f in (hard_reward, character_reward):
        with pytest.raises(ValueError):
            f(["a"], ["a", "b"])


@pytest.fixture(scope="module")
def scorer():
    from socialnav_moe.scoring.bertscore import get_scorer
    return get_scorer("minilm", 6)


CANDS = ["The robot should make a slight right turn at a slow speed.",
         "Turn right slowly to pass the group.", "It should stop and wait.",
         "Move forward at a fast pace.", "", "go go go go"]


def test_ssr_equals_bert_score_f1(scorer):
    import bert_score

    from socialnav_moe.scoring.bertscore import resolve_model

    refs = [REF] * len(CANDS)
    ours = ssr_reward(CANDS, refs, scorer=scorer)
    ref_scorer = bert_score.BERTScorer(model_type=resolve_model("minilm"), num_layers=6,
                                       batch_size=64)
    # bert_score 0.3.13 cannot encode an empty text under transformers 5 (it calls the removed
    # build_inputs_with_special_tokens); compare the others, and the empty one by definition.
    # And bert_score's best match also runs over padding (cosine 0), so where a token's best
    # cosine is negative ("go go go go") it scores 0 instead; eq. (8) takes the true maximum.
    nonempty = [i for i, c in enumerate(CANDS) if c and c != "go go go go"]
    _, _, theirs = ref_scorer.score([CANDS[i] for i in nonempty], [refs[i] for i in nonempty])
    for i, b in zip(nonempty, theirs.tolist()):
        assert ours[i] == pytest.approx(b, abs=1e-5)
    assert ours[0] == pytest.approx(1.0, abs=1e-5)       # identical text
    assert ours[4] == 0.0                                 # empty response
    assert ours[1] > ours[3]                              # closer meaning scores higher


def test_ssr_reuses_one_model(scorer):
    from socialnav_moe.scoring.bertscore import get_scorer
    assert get_scorer("minilm", 6) is scorer
    assert ssr_reward(["stop"], ["stop"]) == ssr_reward(["stop"], ["stop"], scorer=scorer)


def test_equation_functions_by_hand():
    import torch

    from socialnav_moe.scoring.bertscore import f1, greedy_precision_recall

    sim = torch.tensor([[0.9, 0.1, 0.2], [0.3, 0.5, 0.4]])
    p, r = greedy_precision_recall(sim, torch.tensor([True, True]), torch.tensor([True, True, False]))
    assert float(p) == pytest.approx((0.9 + 0.5) / 2) and float(r) == pytest.approx((0.9 + 0.5) / 2)
    assert float(f1(torch.tensor(0.5), torch.tensor(1.0))) == pytest.approx(2 * 0.5 / 1.5)
    assert math.isclose(float(f1(p, r)), float(p))
