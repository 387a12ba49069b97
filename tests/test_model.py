"""Tokenizer, processor, VLM build (configs and local checkpoints), save/load round trips."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from socialnav_moe.model.build import build, make_processor  # noqa: E402
from socialnav_moe.model.moe import MoEBlock, moe_blocks, upcycle  # noqa: E402
from socialnav_moe.model.tokenizer import train_tokenizer  # noqa: E402
from socialnav_moe.model.weights import CheckpointError, load, read_state_dict, save  # noqa: E402  # noqa: E402

SIZES = dict(hidden=32, layers=4, heads=4, intermediate=64, image_size=32, patch=8, vision_hidden=32,
             vision_layers=2, vision_heads=4, vision_intermediate=64, max_positions=256)
TEXTS = ["Two pedestrians walk towards the robot from the left.",
         "The robot should slow down and keep to the right side of the corridor.",
         "A group of people stands near the door; turn right and keep distance."] * 10
DIALOGUE = [
    {"role": "user", "content": "<image>\nWhat do you see?"},
    {"role": "assistant", "content": "Two pedestrians walk towards the robot."},
    {"role": "user", "content": "What should the robot do?"},
    {"role": "assistant", "content": "Slow down and keep to the right."},
]


@pytest.fixture(scope="module")
def tokenizer():
    return train_tokenizer(TEXTS, 320)


def _image(seed=0):
    return (np.random.RandomState(seed).rand(40, 48, 3) * 255).astype(np.uint8)


def _batch(processor):
    messages = [{"role": "user", "content": [{"type": "image", "image": _image()},
                                             {"type": "text", "text": "What do you see?"}]},
                {"role": "assistant", "content": [{"type": "text", "text": "Two pedestrians."}]}]
    return dict(processor.apply_chat_template([messages], tokenize=True, return_dict=True,
                                              return_tensors="pt"))


def _logits(model, batch):
    with torch.no_grad():
        return model(**batch).logits


# --- tokenizer ----------------------------------------------------------------------------------

def test_image_token_is_one_token(tokenizer):
    ids = tokenizer.encode("<image>\nhello", add_special_tokens=False)
    assert ids[0] == tokenizer.convert_tokens_to_ids("<image>")
    assert tokenizer.convert_ids_to_tokens(ids[0]) == "<image>"
    assert tokenizer.decode(tokenizer.encode("Keep to the right.", add_special_tokens=False)) == "Keep to the right."


def test_tokenizer_is_deterministic(tokenizer):
    assert train_tokenizer(TEXTS, 320).get_vocab() == tokenizer.get_vocab()


def test_chat_template_renders_multi_turn(tokenizer):
    text = tokenizer.apply_chat_template(DIALOGUE, tokenize=False)
    assert text == ("<s><|user|>\n<image>\nWhat do you see?\n<|assistant|>\nTwo pedestrians walk towards "
                    "the robot.</s>\n<|user|>\nWhat should the robot do?\n<|assistant|>\nSlow down and keep "
                    "to the right.</s>\n")
    prompt = tokenizer.apply_chat_template(DIALOGUE[:1], tokenize=False, add_generation_prompt=True)
    assert prompt.endswith("<|assistant|>\n")


def test_assistant_mask_covers_assistant_tokens_only(tokenizer):
    out = tokenizer.apply_chat_template(DIALOGUE, tokenize=True, return_dict=True,
                                        return_assistant_tokens_mask=True)
    ids, mask = out["input_ids"], out["assistant_masks"]
    masked = [i for i, m in zip(ids, mask) if m]
    assert tokenizer.decode(masked) == ("Two pedestrians walk towards the robot.</s>"
                                        "Slow down and keep to the right.</s>")
    first = mask.index(1)
    assert tokenizer.decode(ids[:first]).endswith("<|assistant|>\n")


# --- build and processor ------------------------------------------------------------------------

@pytest.mark.parametrize("vision", ["siglip", "clip"])
def test_processor_expands_image_tokens(tokenizer, vision):
    model = build("phi", vision, SIZES, tokenizer, seed=0)
    proc = make_processor(tokenizer, model.config)
    out = proc(images=[_image()], text=["<image>\nWhat do you see?"], return_tensors="pt")
    n = (SIZES["image_size"] // SIZES["patch"]) ** 2
    assert model.config.image_seq_length == n
    assert int((out["input_ids"] == model.config.image_token_id).sum()) == n
    assert out["pixel_values"].shape == (1, 3, 32, 32) and out["pixel_values"].dtype == torch.float32
    assert _logits(model, dict(out)).shape[:2] == out["input_ids"].shape


def test_build_is_deterministic(tokenizer):
    a = build("stablelm", "siglip", SIZES, tokenizer, seed=5)
    b = build("stablelm", "siglip", SIZES, tokenizer, seed=5)
    c = build("stablelm", "siglip", SIZES, tokenizer, seed=6)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_unknown_family_is_refused(tokenizer):
    with pytest.raises(ValueError, match="slm"):
        build("llama", "siglip", SIZES, tokenizer, seed=0)
    with pytest.raises(ValueError, match="sizes"):
        build("phi", "siglip", {"hidden": 32}, tokenizer, seed=0)


# --- save / load --------------------------------------------------------------------------------

@pytest.mark.parametrize("slm,vision", [("phi", "siglip"), ("qwen", "clip"), ("stablelm", "siglip")])
def test_round_trip_dense_and_moe(tokenizer, tmp_path, slm, vision):
    model = build(slm, vision, SIZES, tokenizer, seed=1)
    proc = make_processor(tokenizer, model.config)
    batch = _batch(proc)
    save(model, proc, tmp_path / "dense")
    dense, proc2 = load(tmp_path / "dense")
    assert torch.equal(_logits(dense, batch), _logits(model, batch))
    assert type(proc2).__name__ == "LlavaProcessor"
    assert torch.equal(_batch(proc2)["input_ids"], batch["input_ids"])

    upcycle(model, experts=4, top_k=2)
    with torch.no_grad():  # make the experts and the router distinct so routing matters
        for name, p in model.named_parameters():
            if ".mlp." in name and ".language_model." in name:
                p.add_(0.05 * torch.randn_like(p))
    save(model, proc, tmp_path / "moe")
    moe_model, _ = load(tmp_path / "moe")
    assert isinstance(moe_model.model.language_model.layers[0].mlp, MoEBlock)
    assert moe_model.model.language_model.layers[0].mlp.top_k == 2
    assert moe_model.config.socialnav_moe == model.config.socialnav_moe
    assert torch.equal(_logits(moe_model, batch), _logits(model, batch))


@pytest.mark.parametrize("policy", ["float32", "bfloat16", "mixed"])
def test_save_and_load_keep_every_tensors_dtype(tokenizer, tmp_path, policy):
    model = upcycle(build("phi", "siglip", SIZES, tokenizer, seed=1), experts=2, top_k=1)
    if policy == "bfloat16":
        model.to(torch.bfloat16)
    elif policy == "mixed":  # a bf16 language model beside an fp32 tower, projector and routers
        model.model.language_model.to(torch.bfloat16)
        for block in moe_blocks(model):
            block.router.float()
    saved = {k: v.dtype for k, v in model.state_dict().items()}
    save(model, make_processor(tokenizer, model.config), tmp_path / "m")
    again, _ = load(tmp_path / "m")
    assert {k: v.dtype for k, v in again.state_dict().items()} == saved
    assert len(set(saved.values())) == (2 if policy == "mixed" else 1)
    assert all(p.requires_grad for p in again.parameters())  # as a freshly built model's
    tied = again.config.tie_word_embeddings
    assert (again.lm_head.weight.data_ptr() == again.get_input_embeddings().weight.data_ptr()) == tied
    state, want = again.state_dict(), model.state_dict()
    assert all(torch.equal(state[k], want[k]) for k in want)


def _rewrite(path, edit):
    from safetensors.torch import save_file

    state = read_state_dict(path)
    edit(state)
    save_file(state, str(path / "model.safetensors"), metadata={"format": "pt"})


def test_load_refuses_missing_unexpected_and_misshaped(tokenizer, tmp_path):
    model = upcycle(build("phi", "siglip", SIZES, tokenizer, seed=0), 2, 1)
    save(model, tokenizer, tmp_path / "m")
    key = "model.language_model.layers.0.mlp.experts.1.fc2.weight"
    _rewrite(tmp_path / "m", lambda s: s.pop(key))
    with pytest.raises(CheckpointError, match="missing keys.*experts.1.fc2.weight"):
        load(tmp_path / "m")

    save(model, tokenizer, tmp_path / "m")
    _rewrite(tmp_path / "m", lambda s: s.update({"model.extra.weight": torch.zeros(2)}))
    with pytest.raises(CheckpointError, match="unexpected keys.*model.extra.weight"):
        load(tmp_path / "m")

    save(model, tokenizer, tmp_path / "m")
    router = "model.language_model.layers.2.mlp.router.weight"
    _rewrite(tmp_path / "m", lambda s: s.update({router: torch.zeros(3, 32)}))
    with pytest.raises(CheckpointError, match="shape mismatches.*router"):
        load(tmp_path / "m")

    # a config saying MoE on a dense checkpoint is refused too
    save(build("phi", "siglip", SIZES, tokenizer, seed=0), tokenizer, tmp_path / "d")
    cfg = json.loads((tmp_path / "d" / "config.json").read_text())
    cfg["socialnav_moe"] = model.config.socialnav_moe
    (tmp_path / "d" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="missing keys"):
        load(tmp_path / "d")


def test_save_with_tokenizer_loads_tokenizer(tokenizer, tmp_path):
    model = build("qwen", "siglip", SIZES, tokenizer, seed=0)
    save(model, tokenizer, tmp_path / "m")
    _, tok = load(tmp_path / "m")
    assert tok.get_vocab() == tokenizer.get_vocab() and tok.chat_template == tokenizer.chat_template
    assert not any(p.name.startswith(".m.") for p in tmp_path.iterdir())  # no temporary left


# --- build_pretrained from local tiny checkpoints -----------------------------------------------

def _gpt2_like_tokenizer():
    """A tokenizer without <image>, pad or chat template (like a published LM's)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    tok.train_from_iterator(TEXTS, trainers.BpeTrainer(
        vocab_size=300, special_tokens=["<|endoftext|>"], show_progress=False,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet()))
    return PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|endoftext|>",
                                   bos_token="<|endoftext|>")


def test_build_pretrained_from_local_checkpoints(tmp_path):
    from transformers import CLIPVisionConfig, CLIPVisionModel, PhiConfig, PhiForCausalLM, SiglipConfig, SiglipModel

    from socialnav_moe.model.build import build_pretrained

    tok = _gpt2_like_tokenizer()
    lm = PhiForCausalLM(PhiConfig(vocab_size=len(tok), hidden_size=32, intermediate_size=64,
                                  num_hidden_layers=2, num_attention_heads=4,
                                  max_position_embeddings=128))
    lm.to(torch.float16).save_pretrained(tmp_path / "lm")  # as Phi-2 ships: fp16
    lm.float()
    tok.save_pretrained(tmp_path / "lm")
    vision = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=4,
                  image_size=32, patch_size=8)
    full = SiglipModel(SiglipConfig(text_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                                                     num_attention_heads=4, vocab_size=50),
                                    vision_config=vision))
    full.save_pretrained(tmp_path / "siglip")
    CLIPVisionModel(CLIPVisionConfig(**vision)).save_pretrained(tmp_path / "clip")

    ids = torch.tensor([tok.encode("Keep to the right of the corridor.")])
    with torch.no_grad():
        lm_logits = lm(input_ids=ids).logits
    model, proc = build_pretrained(str(tmp_path / "lm"), str(tmp_path / "siglip"), seed=0)
    assert {p.dtype for p in model.parameters()} == {torch.float32}  # fp32 master weights
    assert torch.allclose(_logits(model, {"input_ids": ids})[..., :len(tok)], lm_logits, atol=1e-5)
    assert proc.tokenizer.convert_ids_to_tokens(model.config.image_token_id) == "<image>"
    assert model.get_input_embeddings().weight.shape[0] == len(proc.tokenizer) == len(tok) + 2
    vt = full.vision_model.encoder.layers[0].mlp.fc1.weight
    assert torch.equal(model.model.vision_tower.encoder.layers[0].mlp.fc1.weight, vt)
    assert not hasattr(model.model.vision_tower, "head")
    batch = _batch(proc)
    assert _logits(model, batch).shape[:2] == batch["input_ids"].shape
    save(model, proc, tmp_path / "vlm")
    again, _ = load(tmp_path / "vlm")
    assert torch.equal(_logits(again, batch), _logits(model, batch))

    clip_model, clip_proc = build_pretrained(str(tmp_path / "lm"), str(tmp_path / "clip"), seed=0)
    assert clip_model.config.vision_feature_select_strategy == "default"
    out = _batch(clip_proc)
    assert int((out["input_ids"] == clip_model.config.image_token_id).sum()) == 16
    assert _logits(clip_model, out).shape[:2] == out["input_ids"].shape


def test_package_import_is_light():
    code = "import sys, socialnav_moe.model; print('torch' in sys.modules, 'transformers' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_saved_directory_also_opens_with_from_pretrained(tokenizer, tmp_path):
    from transformers import LlavaForConditionalGeneration

    model = build("phi", "clip", SIZES, tokenizer, seed=0)
    proc = make_processor(tokenizer, model.config)
    save(model, proc, tmp_path / "m")
    again = LlavaForConditionalGeneration.from_pretrained(tmp_path / "m")
    batch = _batch(proc)
    assert torch.equal(_logits(again, batch), _logits(model, batch))
    loaded, _ = load(tmp_path / "m")
    assert loaded.generation_config.pad_token_id == tokenizer.pad_token_id


def test_phi_activation_is_phi_2s_tanh_gelu(tokenizer):
    from transformers.activations import ACT2FN

    act = build("phi", "siglip", SIZES, tokenizer).config.text_config.hidden_act
    x = torch.linspace(-8, 8, 2001)
    want = 0.5 * x * (1 + torch.tanh(math.sqrt(2 / math.pi) * (x + 0.044715 * x ** 3)))  # Phi-2's gelu_new
    torch.testing.assert_close(ACT2FN[act](x), want, rtol=1e-6, atol=1e-6)
    assert act != "gelu_new"  # the fused kernel, not the five-op one
