import numpy as np
import pytest

from socialnav_moe.evaluate import metrics as M

REF = "The robot should make a slight right turn at a slow speed. It keeps to the right."


def test_rescale_by_hand():
    assert M.rescale(0.8, 0.6) == pytest.approx(0.5)
    assert M.rescale(0.6, 0.6) == 0.0 and M.rescale(0.5, 0.6) < 0  # below baseline: negative


def test_unrelated_pairs_never_pair_a_text_with_itself():
    a, b = M.unrelated_pairs(["x", "y", "z"], 200, seed=1)
    assert all(p != q for p, q in zip(a, b))
    assert (a, b) == M.unrelated_pairs(["x", "y", "z"], 200, seed=1)


def test_sbert_cos_equals_sentence_transformers():
    from sentence_transformers import SentenceTransformer, util

    from socialnav_moe.scoring.bertscore import resolve_model

    preds, refs = ["Turn right slowly.", "Stop now."], ["Make a slight right turn.", "Go fast."]
    st = SentenceTransformer(resolve_model("minilm"), device="cpu")
    want = [float(util.cos_sim(st.encode(p), st.encode(r))) for p, r in zip(preds, refs)]
    assert M.sbert_cos(preds, refs) == pytest.approx(want, abs=1e-5)


class _Vec:
    """Two-dimensional word vectors for a hand computation."""
    table = {"go": np.array([1.0, 0.0]), "stop": np.array([0.0, 1.0]), "now": np.array([0.0, 3.0])}

    def __call__(self, w):
        return self.table[w]


def test_sms_by_hand():
    v = _Vec()
    # "go." -> [1,0] (weight 1); "stop now." -> mean([0,1],[0,3]) = [0,2] (weight 1)
    d = np.hypot(1.0, 2.0)
    assert M.sentence_movers_similarity("go.", "stop now.", v) == pytest.approx(np.exp(-d))
    # two sentences, word-count weights 1/3 and 2/3, against one: EMD = 1/3*0 + 2/3*|[0,2]-[1,0]|
    assert M.sentence_movers_similarity("go. stop now.", "go.", v) == pytest.approx(
        np.exp(-(2 / 3) * d))


def test_sms_properties_with_the_bundled_vectors():
    same = M.sms([REF], [REF])[0]
    swapped = M.sms(["It keeps to the right. The robot should make a slight right turn at a slow speed."], [REF])[0]
    related = M.sms(["The robot should turn right slowly. It keeps right."], [REF])[0]
    unrelated = M.sms(["Bananas are yellow fruit. The museum opens on Sunday afternoons after lunch."], [REF])[0]
    assert same == pytest.approx(1.0)
    assert swapped == pytest.approx(1.0)          # sentence order does not matter
    assert 0 < unrelated < related < 1.0
    assert M.sms([""], [REF]) == [0.0]
