"""The paper profile on toy checkpoints and data in their published formats (issue 31, item 2).

``tests/paper_formats.py`` writes the stand-ins. Here: they are in the formats they claim; every
architecture's tokenizer gets the project's chat template unless its own marks the answers;
the report's figures take the annotated action as evaluation does; and the paper profile's DAG
runs on them, the final recipe (Table I) through every stage to the tables and the page and the
CLIP tower through Step I, with Step I's real inputs in the DAG. ``PAPER_DAG=full`` runs every
table instead (CI runs it after the suite).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import paper_formats as PF
import pytest
import yaml
from conftest import run_snakemake

from socialnav_moe.checkout import copy_workflow

ROOT = Path(__file__).resolve().parents[1]
SUITE_TABLES = ["table1_efficiency"]  # the final recipe
CLIP_STEP_I = "results/paper/phi-clip/align/model"  # the other tower's processor and feature layer


@pytest.fixture(scope="module")
def stand_ins(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("paper-formats") / "inputs"
    PF.build(root)
    return root


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def test_the_stand_ins_are_in_their_published_formats(stand_ins):
    from safetensors import safe_open
    from transformers import AutoTokenizer

    classes = {slm: _json(stand_ins / slm / "tokenizer_config.json")["tokenizer_class"]
               for slm in ("phi", "qwen", "stablelm", "bert-base-uncased", "roberta-large")}
    assert classes == {"phi": "CodeGenTokenizer", "qwen": "Qwen2Tokenizer", "stablelm": "GPT2Tokenizer",
                       "bert-base-uncased": "BertTokenizer", "roberta-large": "RobertaTokenizer"}
    phi = AutoTokenizer.from_pretrained(stand_ins / "phi")
    assert phi.pad_token is None and not phi.chat_template
    qwen = AutoTokenizer.from_pretrained(stand_ins / "qwen")
    assert qwen.bos_token is None and qwen.pad_token == qwen.eos_token and "<|im_start|>" in qwen.chat_template
    for slm, dtype in (("phi", "F16"), ("qwen", "BF16"), ("stablelm", "BF16")):
        assert _json(stand_ins / slm / "config.json")["vocab_size"] > len(AutoTokenizer.from_pretrained(stand_ins / slm))
        with safe_open(str(stand_ins / slm / "model.safetensors"), "pt") as f:
            assert {f.get_slice(k).get_dtype() for k in f.keys()} == {dtype}, slm
    for tower in ("siglip", "clip"):  # full dual encoders, not vision-only checkpoints
        assert {"text_config", "vision_config"} <= set(_json(stand_ins / tower / "config.json"))
    assert _json(stand_ins / "clip" / "preprocessor_config.json")["feature_extractor_type"] == "CLIPFeatureExtractor"
    records = _json(stand_ins / "SNEI" / "snei_llava.json")
    assert isinstance(records, list) and all("/" in r["image"] and "meta" not in r for r in records)
    captions = _json(stand_ins / "LLaVA-Pretrain" / "blip_laion_cc_sbu_558k.json")
    firsts = [r["conversations"][0]["value"] for r in captions]
    assert any(q.startswith("<image>") for q in firsts) and any(q.endswith("<image>") for q in firsts)


def test_a_checkpoints_template_is_kept_only_with_a_generation_block(stand_ins):
    """ChatML (``add_generation_prompt`` but no ``{% generation %}``) and no template at all are
    replaced; a template that marks the answers is kept, and its mask covers the answer."""
    from transformers import AutoTokenizer

    from socialnav_moe.model.tokenizer import CHAT_TEMPLATE, ensure_image_token, has_generation_block

    assert not has_generation_block(PF.CHATML) and "generation" in PF.CHATML
    assert has_generation_block("{%- generation -%}{{ x }}{% endgeneration %}")
    assert not has_generation_block("{# {% generation %} #} no end tag")
    for slm in ("phi", "qwen", "stablelm"):
        tok = AutoTokenizer.from_pretrained(stand_ins / slm)
        ensure_image_token(tok)
        assert tok.chat_template == CHAT_TEMPLATE and tok.pad_token is not None, slm
    marked = ("{% for m in messages %}{{ '<|im_start|>' + m['role'] + '\\n' }}{% if m['role'] == 'assistant' %}"
              "{% generation %}{{ m['content'] + '<|im_end|>' }}{% endgeneration %}"
              "{% else %}{{ m['content'] + '<|im_end|>' }}{% endif %}{{ '\\n' }}{% endfor %}")
    tok = AutoTokenizer.from_pretrained(stand_ins / "qwen")
    tok.chat_template = marked
    ensure_image_token(tok)
    assert tok.chat_template == marked
    out = tok.apply_chat_template([{"role": "user", "content": "Hi"}, {"role": "assistant", "content": "Stop."}],
                                  return_dict=True, return_assistant_tokens_mask=True)
    answer = [t for t, m in zip(out["input_ids"], out["assistant_masks"]) if m]
    assert tok.decode(answer) == "Stop.<|im_end|>"


def test_the_figures_take_the_annotated_action_as_evaluation_does(tmp_path):
    """Real SNEI has no ``meta.action``: the figures parse the reference answer, as
    evaluation's ``truth_action``, and leave out a record whose reference names no direction."""
    from socialnav_moe.report import figures as F

    test = {"a": {"id": "a", "image": "a.jpg"}, "b": {"id": "b", "image": "b.jpg"},
            "c": {"id": "c", "image": "c.jpg", "meta": {"action": {"direction": "stop", "speed": "slow"}}}}
    rows = [{"id": "a", "reference": "Make a slight right at a moderate speed.", "prediction": "Stop."},
            {"id": "b", "reference": PF.NO_DIRECTION, "prediction": "Stop."},
            {"id": "c", "reference": "Whatever.", "prediction": "Turn left."}]
    items = F.samples({F.OURS: rows}, test, tmp_path)
    assert [(s.id, s.truth) for s in items] == [("a", ("slight right", "moderate")), ("c", ("stop", "slow"))]
    assert [s.id for s in F.failure_cases(items, 4)] == ["a", "c"]


@pytest.fixture(scope="module")
def paper_run(stand_ins, tmp_path_factory):
    """The paper profile's DAG in a copy of the workflow on the stand-ins: ``(tree, process)``."""
    tree = tmp_path_factory.mktemp("paper-dag")
    copy_workflow(ROOT, tree)
    full = os.environ.get("PAPER_DAG") == "full"
    (tree / "config.yaml").write_text(yaml.safe_dump(PF.paper_config(stand_ins, None if full else SUITE_TABLES),
                                                     sort_keys=False), encoding="utf-8")
    return tree, run_snakemake("--cores", "2", "--", "reports/all", CLIP_STEP_I, cwd=tree, timeout=3000)


def test_the_paper_profile_runs_through_every_stage_to_its_tables_and_page(paper_run):
    tree, res = paper_run
    assert res.returncode == 0, res.stderr[-4000:]
    cfg = yaml.safe_load((tree / "config.yaml").read_text())
    out = tree / "reports" / "paper"
    for table in [*cfg["ablations"], "claims"]:
        assert (out / "tables" / f"{table}.md").stat().st_size > 0, table
    assert "SocialNav" in (out / "index.html").read_text(encoding="utf-8")
    final = tree / "results/paper/phi-siglip/frozen-multi-augmented/seed0/sft/gspo-ssr"
    assert (final / "rft.json").is_file() and (final / "moe-e4k1/metrics.json").is_file()
    assert (tree / "results/paper/phi-clip/align/model/model.safetensors").is_file()
    metrics = _json(final / "moe-e4k1/metrics.json")
    assert metrics["action_left_out"] > 0  # the reference that names no direction


def _to_run(tree: Path) -> dict[str, int]:
    res = run_snakemake("-n", "--cores", "2", "--", "reports/all", CLIP_STEP_I, cwd=tree)
    assert res.returncode == 0, res.stderr[-3000:]
    if "Nothing to be done" in res.stdout + res.stderr:
        return {}
    stats = res.stdout.split("Job stats:", 1)[1].split("\n\n", 1)[0].splitlines()[3:]
    return {rule: int(n) for rule, n in (line.split() for line in stats) if rule != "total"}


def test_editing_step_is_inputs_reruns_step_i(paper_run, stand_ins):
    """A changed LLaVA-558K caption file reruns every Step I; rewritten weights of the Phi
    checkpoint rerun Phi's Step I and not the others'; a touch with the same bytes reruns nothing."""
    tree, res = paper_run
    assert res.returncode == 0
    assert _to_run(tree) == {}
    corpus = stand_ins / "LLaVA-Pretrain" / "blip_laion_cc_sbu_558k.json"
    original = corpus.read_bytes()
    corpus.write_bytes(original)  # same bytes, new time
    assert _to_run(tree) == {}
    records = json.loads(original)
    records[0]["conversations"][1]["value"] = "a different caption"
    corpus.write_text(json.dumps(records), encoding="utf-8")
    aligns = {p.parents[1].name for p in (tree / "results/paper").glob("*/align/model")}
    try:
        assert _to_run(tree).get("align") == len(aligns)
    finally:
        corpus.write_bytes(original)
    weights = stand_ins / "phi" / "model.safetensors"
    kept = weights.read_bytes()
    try:
        from safetensors.torch import load_file, save_file

        tensors = load_file(str(weights))
        name = sorted(tensors)[0]
        tensors[name] = tensors[name] + 1
        save_file(tensors, str(weights), metadata={"format": "pt"})
        phi = {a for a in aligns if a.startswith("phi-")}
        assert phi and _to_run(tree).get("align") == len(phi)
    finally:
        weights.write_bytes(kept)
