"""Toy stand-ins, in their published formats, for everything the paper profile reads (issue 31).

Nothing here is the project's own format: each folder is laid out as the real checkpoint or
data set is, with the real classes' files, so that the paper profile's code meets what a user
points it at.

* ``siglip/``: a full ``SiglipModel`` (text and vision towers, pooling head) with its
  ``SiglipImageProcessor``; ``clip/``: a full ``CLIPModel`` with the old-style
  ``CLIPFeatureExtractor`` config that ``openai/clip-vit-large-patch14-336`` ships (integer
  ``size`` and ``crop_size``).
* ``phi/``: fp16 ``PhiForCausalLM`` with a ``CodeGenTokenizer`` (``<|endoftext|>`` as bos, eos
  and unk, no pad, no chat template); ``qwen/``: bf16 ``Qwen2ForCausalLM`` with a
  ``Qwen2Tokenizer`` (no bos, pad = eos, Qwen1.5's ChatML chat template); ``stablelm/``: bf16
  ``StableLmForCausalLM`` with a ``GPT2Tokenizer``. Each config's vocabulary is larger than its
  tokenizer (Phi-2: 51,200 rows for 50,295 tokens).
* ``bert-base-uncased/`` (12 layers, ``BertTokenizer``) and ``roberta-large/`` (24 layers,
  ``RobertaTokenizer``): the metric models of the SSR reward and of BERTScore.
* ``SNEI/``: a JSON array of LLaVA-format records, images in subfolders, dialogues of one to
  five turns whose action question is phrased several ways; some action answers name no
  direction.
* ``LLaVA-Pretrain/``: ``blip_laion_cc_sbu_558k.json`` (and its ``_meta.json``) with images in
  shard folders (``00000/000000012.jpg``), ``<image>`` before or after the instruction.

``python tests/paper_formats.py OUT`` writes them under ``OUT`` with ``OUT/config.yaml``: the
project's config whose paper profile reads them (small epochs and sizes, the paper's stages and
settings otherwise). ``tests/test_paper_formats.py`` runs the paper profile's DAG on it.
"""

from __future__ import annotations

import json
import random
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
EOT = "<|endoftext|>"
# Qwen1.5's chat template as its tokenizer_config.json ships it (no {% generation %} block).
CHATML = ("{% for message in messages %}{% if loop.first and messages[0]['role'] != 'system' %}"
          "{{ '<|im_start|>system\nYou are a helpful assistant<|im_end|>\n' }}{% endif %}"
          "{{'<|im_start|>' + message['role'] + '\n' + message['content'] + '<|im_end|>' + '\n'}}"
          "{% endfor %}{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}")
CLIP_MEAN, CLIP_STD = [0.48145466, 0.4578275, 0.40821073], [0.26862954, 0.26130258, 0.27577711]
IMAGE_SIZE = 32
N_SNEI, N_TEST, N_CAPTIONS = 40, 8, 48

ACTIONS = ["The robot should move forward slowly.", "Stop and wait for the group to cross.",
           "Make a slight right at a moderate speed.", "Turn left carefully to avoid the bench.",
           "Keep going straight at a normal pace.", "Slow down and keep to the right."]
NO_DIRECTION = "Keep a respectful distance from the people."  # the reference names no direction
ACTION_QUESTIONS = ["What should the robot do next?", "What action should the robot take?",
                    "How should the robot proceed?"]
TURNS = [("Describe the people in front of the robot.", "Two pedestrians walk toward the robot."),
         ("Where will they be in a few seconds?", "They will pass on the robot's left side."),
         ("Is anyone blocking the path?", "A person is standing still near the door.")]
CAPTIONS = ["a red bench beside a walkway", "people walking in a bright corridor",
            "a wet floor sign in a hallway", "two students talking near a door"]
INSTRUCTIONS = ["Render a clear and concise summary of the photo.", "Describe the image concisely.",
                "Share a concise interpretation of the image provided."]


def _image(path: Path, seed: int) -> None:
    import numpy as np
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = np.random.default_rng(seed).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    Image.fromarray(pixels).save(path, format="JPEG", quality=90)


def snei(root: Path) -> list[str]:
    """``root/SNEI``: ``snei_llava.json`` (a JSON array) and ``images/<sequence>/<frame>.jpg``."""
    rng, records = random.Random(0), []
    for i in range(N_SNEI):
        image = f"seq_{i % 5:02d}/frame_{i:04d}.jpg"
        _image(root / "SNEI" / "images" / image, i)
        turns = TURNS[: rng.randint(0, len(TURNS))]
        answer = NO_DIRECTION if i % 8 == 2 else ACTIONS[i % len(ACTIONS)]
        pairs = [*turns, (ACTION_QUESTIONS[i % len(ACTION_QUESTIONS)], answer)]
        if i % 4 == 0:
            pairs.append(("Why?", "To leave the pedestrians enough space to pass."))
        conv = []
        for k, (q, a) in enumerate(pairs):
            conv += [{"from": "human", "value": f"<image>\n{q}" if k == 0 else q}, {"from": "gpt", "value": a}]
        records.append({"id": f"snei-{i:03d}", "image": image, "conversations": conv})
    (root / "SNEI" / "snei_llava.json").write_text(json.dumps(records, indent=1), encoding="utf-8")
    return [t for r in records for c in r["conversations"] for t in [c["value"]]]


def llava_pretrain(root: Path) -> list[str]:
    """``root/LLaVA-Pretrain``: the 558K caption file, its meta file and sharded images."""
    folder, records = root / "LLaVA-Pretrain", []
    for i in range(N_CAPTIONS):
        image = f"{i // 16:05d}/{i * 7:09d}.jpg"
        _image(folder / "images" / image, 1000 + i)
        q = INSTRUCTIONS[i % len(INSTRUCTIONS)]
        q = f"{q}\n<image>" if i % 2 else f"<image>\n{q}"
        records.append({"id": f"{i * 7:09d}", "image": image, "conversations": [
            {"from": "human", "value": q}, {"from": "gpt", "value": CAPTIONS[i % len(CAPTIONS)]}]})
    (folder / "blip_laion_cc_sbu_558k.json").write_text(json.dumps(records), encoding="utf-8")
    meta = [{"id": r["id"], "image": r["image"], "blip_caption": r["conversations"][1]["value"]} for r in records]
    (folder / "blip_laion_cc_sbu_558k_meta.json").write_text(json.dumps(meta), encoding="utf-8")
    return [c["value"] for r in records for c in r["conversations"]]


def _bpe(texts: list[str], out: Path, specials: list[str], vocab_size: int = 420) -> tuple[str, str]:
    """A byte-level BPE's ``vocab.json`` and ``merges.txt`` (the GPT-2 family's files) in ``out``."""
    from tokenizers import Tokenizer, models, pre_tokenizers, trainers

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.train_from_iterator(texts, trainers.BpeTrainer(
        vocab_size=vocab_size, special_tokens=specials, show_progress=False,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet()))
    out.mkdir(parents=True, exist_ok=True)
    vocab, merges = tok.model.save(str(out))
    return vocab, merges


def _lm(cfg_cls, tokenizer, out: Path, dtype, **extra) -> None:
    import torch
    from transformers import AutoModelForCausalLM

    torch.manual_seed(0)
    ids = dict(bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
               pad_token_id=tokenizer.pad_token_id)
    cfg = cfg_cls(vocab_size=len(tokenizer) + 37, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                  num_attention_heads=2, max_position_embeddings=512, **{k: v for k, v in ids.items() if v is not None},
                  **extra)
    AutoModelForCausalLM.from_config(cfg).to(dtype).save_pretrained(out)
    tokenizer.save_pretrained(out)


def language_models(root: Path, texts: list[str]) -> None:
    """``phi/``, ``qwen/`` and ``stablelm/``, each with its own tokenizer class and dtype."""
    import torch
    from transformers import CodeGenTokenizer, GPT2Tokenizer, PhiConfig, Qwen2Config, Qwen2Tokenizer, StableLmConfig

    files = _bpe(texts, root / "tokenizer-files", [EOT, "<|im_start|>", "<|im_end|>"])
    phi_tok = CodeGenTokenizer(*files, unk_token=EOT, bos_token=EOT, eos_token=EOT)
    _lm(PhiConfig, phi_tok, root / "phi", torch.float16, partial_rotary_factor=0.4)
    qwen_tok = Qwen2Tokenizer(*files, unk_token=None, bos_token=None, eos_token=EOT, pad_token=EOT,
                              extra_special_tokens=["<|im_start|>", "<|im_end|>"])
    qwen_tok.chat_template = CHATML
    _lm(Qwen2Config, qwen_tok, root / "qwen", torch.bfloat16, num_key_value_heads=2)
    stable_tok = GPT2Tokenizer(*files, unk_token=EOT, bos_token=EOT, eos_token=EOT)
    _lm(StableLmConfig, stable_tok, root / "stablelm", torch.bfloat16, num_key_value_heads=2)


def _vision() -> dict:
    return dict(image_size=IMAGE_SIZE, patch_size=8, hidden_size=32, intermediate_size=64,
                num_hidden_layers=2, num_attention_heads=2)


def _text(vocab: int) -> dict:
    return dict(vocab_size=vocab, bos_token_id=0, eos_token_id=1, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                num_attention_heads=2, max_position_embeddings=64)


def vision_towers(root: Path) -> None:
    """``siglip/`` (full SigLIP, its image processor) and ``clip/`` (full CLIP, an old-style
    feature-extractor config)."""
    import torch
    from transformers import CLIPConfig, CLIPModel, SiglipConfig, SiglipImageProcessor, SiglipModel

    torch.manual_seed(0)
    SiglipModel(SiglipConfig(text_config=_text(128), vision_config=_vision())).save_pretrained(root / "siglip")
    SiglipImageProcessor(size={"height": IMAGE_SIZE, "width": IMAGE_SIZE}).save_pretrained(root / "siglip")
    clip = CLIPConfig(text_config=_text(128), vision_config=_vision(), projection_dim=16)
    CLIPModel(clip).save_pretrained(root / "clip")
    (root / "clip" / "preprocessor_config.json").write_text(json.dumps({
        "crop_size": IMAGE_SIZE, "do_center_crop": True, "do_normalize": True, "do_resize": True,
        "feature_extractor_type": "CLIPFeatureExtractor", "image_mean": CLIP_MEAN, "image_std": CLIP_STD,
        "resample": 3, "size": IMAGE_SIZE}, indent=2), encoding="utf-8")


def metric_models(root: Path, texts: list[str]) -> None:
    """``bert-base-uncased/`` (WordPiece, 12 layers) and ``roberta-large/`` (byte BPE, 24 layers)."""
    import torch
    from transformers import BertConfig, BertModel, BertTokenizer, RobertaConfig, RobertaModel, RobertaTokenizer

    torch.manual_seed(0)
    words = sorted({w.strip(".,?!'").lower() for t in texts for w in t.split()} - {""})
    chars = sorted({c for t in texts for c in t.lower() if not c.isspace()})
    bert = root / "bert-base-uncased"
    bert.mkdir(parents=True, exist_ok=True)
    vocab = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *chars, *[f"##{c}" for c in chars], *words]
    (bert / "vocab.txt").write_text("\n".join(dict.fromkeys(vocab)) + "\n", encoding="utf-8")
    tok = BertTokenizer(str(bert / "vocab.txt"), do_lower_case=True, model_max_length=512)
    tok.save_pretrained(bert)
    BertModel(BertConfig(vocab_size=len(tok), hidden_size=16, num_hidden_layers=12, num_attention_heads=2,
                         intermediate_size=32, max_position_embeddings=512)).save_pretrained(bert)
    roberta = root / "roberta-large"
    files = _bpe(texts, root / "tokenizer-files" / "roberta", ["<s>", "<pad>", "</s>", "<unk>", "<mask>"])
    rtok = RobertaTokenizer(*files)  # no model_max_length: a folder may name none
    rtok.save_pretrained(roberta)
    RobertaModel(RobertaConfig(vocab_size=len(rtok), hidden_size=16, num_hidden_layers=24, num_attention_heads=2,
                               intermediate_size=32, max_position_embeddings=514, pad_token_id=rtok.pad_token_id,
                               bos_token_id=rtok.bos_token_id, eos_token_id=rtok.eos_token_id)).save_pretrained(roberta)


def paper_config(root: Path, tables: list[str] | None = None) -> dict:
    """The project's config with its paper profile on the stand-ins of ``root``: the paper's
    stages and settings, small epochs and batches, one thread a job. ``tables``: keep only
    these tables' rows (None: every table)."""
    cfg = yaml.safe_load((ROOT / "config.yaml").read_text(encoding="utf-8"))
    cfg["profile"] = "paper"
    if tables is not None:
        cfg["ablations"] = {t: rows for t, rows in cfg["ablations"].items() if t in tables}
    p = cfg["profiles"]["paper"]
    for job in p["resources"].values():
        job.update(threads=1, cpus_per_gpu=1) if "gpu" in job else job.update(threads=1)
    p["data"]["snei"].update(annotations=str(root / "SNEI" / "snei_llava.json"),
                             images=str(root / "SNEI" / "images"), n_test=N_TEST)
    p["model"]["checkpoints"] = {k: str(root / k) for k in ("siglip", "clip", "phi", "qwen", "stablelm")}
    t = p["train"]
    t["align"].update(epochs=1, batch_size=8, dataloader_workers=2, checkpoint_steps=4,
                      corpus=str(root / "LLaVA-Pretrain" / "blip_laion_cc_sbu_558k.json"))
    t["sft"].update(epochs=1, batch_size=8, checkpoint_steps=2)
    t["moeft"].update(epochs=1, batch_size=8, checkpoint_steps=2)
    t["rft"].update(epochs=1, batch_size=8, num_generations=4, steps_per_generation=2, max_completion_length=12,
                    max_prompts=4, eval_prompts=4, eval_samples=1, dpo_batch_size=2, checkpoint_steps=2)
    p["metrics"]["ssr_model"] = str(root / "bert-base-uncased")
    p["eval"].update(bertscore_model=str(root / "roberta-large"), baseline_pairs=200)
    return cfg


def build(root: Path, tables: list[str] | None = None) -> Path:
    """Every stand-in under ``root`` and ``root/config.yaml``; returns the config's path."""
    texts = snei(root) + llava_pretrain(root)
    language_models(root, texts)
    vision_towers(root)
    metric_models(root, texts)
    out = root / "config.yaml"
    out.write_text(yaml.safe_dump(paper_config(root, tables), sort_keys=False), encoding="utf-8")
    return out


if __name__ == "__main__":
    print(build(Path(sys.argv[1]).resolve()))
