"""The tiny/smoke profiles' tokenizer: byte-level BPE trained here with ``tokenizers``.

Choice: byte-level BPE (GPT-2 / Phi / Qwen2 / StableLM all use byte-level BPE), so every string
round-trips exactly and no ``<unk>`` exists. Training is deterministic for the same texts in the
same order (``tokenizers`` BPE breaks frequency ties by byte order).

Special tokens (ids fixed in this order, first in the vocabulary)::

    0 <pad>   1 <s> (bos)   2 </s> (eos, ends every assistant turn)   3 <image>
    4 <|system|>   5 <|user|>   6 <|assistant|>

The chat template renders a LLaVA-style multi-turn dialogue::

    <s><|user|>\\n<image>\\nWhat do you see?\\n<|assistant|>\\nTwo people ahead.</s>\\n<|user|>\\n...

Assistant contents and their ``</s>`` are wrapped in ``{% generation %}`` so that
``apply_chat_template(..., return_assistant_tokens_mask=True, return_dict=True)`` (and TRL's
``assistant_only_loss=True``) mark exactly those tokens. A message's ``content`` may be a string
or a list of parts ``{"type": "image"}`` / ``{"type": "text", "text": ...}`` (TRL's structured
form); an image part renders as ``<image>\\n``.

The paper profile uses the checkpoint's own tokenizer; :func:`ensure_image_token` adds
``<image>`` (and a pad token and this chat template if missing).
"""

from __future__ import annotations

import re
from typing import Iterable

from socialnav_moe.data.snei import IMAGE_TOKEN

PAD_TOKEN = "<pad>"
BOS_TOKEN = "<s>"
EOS_TOKEN = "</s>"
SYSTEM_TOKEN = "<|system|>"
USER_TOKEN = "<|user|>"
ASSISTANT_TOKEN = "<|assistant|>"
SPECIAL_TOKENS = [PAD_TOKEN, BOS_TOKEN, EOS_TOKEN, IMAGE_TOKEN, SYSTEM_TOKEN, USER_TOKEN, ASSISTANT_TOKEN]

# Jinja template; the role markers are literals so that a checkpoint tokenizer that lacks them
# still renders (they are then tokenized as plain text).
CHAT_TEMPLATE = (
    "{{ bos_token }}"
    "{% for message in messages %}"
    "{% if message['content'] is string %}"
    "{% set text = message['content'] %}"
    "{% else %}"
    "{% set ns = namespace(text='') %}"
    "{% for part in message['content'] %}"
    "{% if part['type'] == 'image' %}{% set ns.text = ns.text + '<image>\n' %}"
    "{% elif part['type'] == 'text' %}{% set ns.text = ns.text + part['text'] %}{% endif %}"
    "{% endfor %}"
    "{% set text = ns.text %}"
    "{% endif %}"
    "{% if message['role'] == 'assistant' %}"
    "{{ '<|assistant|>\n' }}{% generation %}{{ text }}{{ eos_token }}{% endgeneration %}{{ '\n' }}"
    "{% elif message['role'] == 'system' %}"
    "{{ '<|system|>\n' + text + '\n' }}"
    "{% else %}"
    "{{ '<|user|>\n' + text + '\n' }}"
    "{% endif %}"
    "{% endfor %}"
    "{% if add_generation_prompt %}{{ '<|assistant|>\n' }}{% endif %}"
)


# A Jinja ``{% generation %}`` ... ``{% endgeneration %}`` block (whitespace control allowed).
_GENERATION_TAG = re.compile(r"\{%-?\s*generation\s*-?%\}")
_END_GENERATION_TAG = re.compile(r"\{%-?\s*endgeneration\s*-?%\}")


def has_generation_block(template: str | None) -> bool:
    """Whether a chat template marks the assistant's tokens with a ``{% generation %}`` block
    (matched as a Jinja tag: ``add_generation_prompt`` in a template is no such block)."""
    return bool(template) and bool(_GENERATION_TAG.search(template)) and bool(_END_GENERATION_TAG.search(template))


def _bpe_tokenizer():
    """An untrained byte-level BPE ``tokenizers.Tokenizer`` (no prefix space, byte decoder)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True)
    tok.decoder = decoders.ByteLevel()
    return tok


def _train(tok, texts: Iterable[str], vocab_size: int) -> None:
    """Train ``tok`` in place on ``texts`` with the full byte alphabet and the special tokens."""
    from tokenizers import pre_tokenizers, trainers

    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        min_frequency=2,
        special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator((str(t) for t in texts), trainer=trainer)


def _wrap(tok):
    """Wrap a trained ``tokenizers.Tokenizer`` as a transformers fast tokenizer with the template."""
    from transformers import PreTrainedTokenizerFast

    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token=BOS_TOKEN,
        eos_token=EOS_TOKEN,
        pad_token=PAD_TOKEN,
        extra_special_tokens={"image_token": IMAGE_TOKEN},
        model_max_length=1_000_000,
        padding_side="right",
        clean_up_tokenization_spaces=False,
    )
    fast.add_special_tokens({"additional_special_tokens": [SYSTEM_TOKEN, USER_TOKEN, ASSISTANT_TOKEN]})
    fast.chat_template = CHAT_TEMPLATE
    return fast


def train_tokenizer(texts: Iterable[str], vocab_size: int):
    """Train a byte-level BPE tokenizer on ``texts``; return a ``PreTrainedTokenizerFast``.

    ``vocab_size`` includes the 7 special tokens and the 256 byte symbols, so it must exceed 263.
    The result has ``<image>`` as one token (``tokenizer.image_token`` / ``image_token_id``), pad,
    bos and eos set, and :data:`CHAT_TEMPLATE` as its chat template.
    """
    if vocab_size <= len(SPECIAL_TOKENS) + 256:
        raise ValueError(f"vocab_size must exceed {len(SPECIAL_TOKENS) + 256}, got {vocab_size}")
    tok = _bpe_tokenizer()
    _train(tok, texts, vocab_size)
    return _wrap(tok)


def ensure_image_token(tokenizer):
    """Make a checkpoint tokenizer LLaVA-ready in place; return the number of tokens added.

    Adds ``<image>`` as a special token if missing, a pad token (``<pad>``) if there is none,
    and :data:`CHAT_TEMPLATE` unless the tokenizer's own template has a ``{% generation %}``
    block (:func:`has_generation_block`): without one the assistant-only loss cannot find the
    answers (Qwen1.5's ChatML template has none, and cannot render TRL's list contents).
    The caller must resize the model's embeddings to ``len(tokenizer)``.
    """
    added = 0
    vocab = tokenizer.get_vocab()
    if IMAGE_TOKEN not in vocab:
        added += tokenizer.add_special_tokens({"additional_special_tokens": [IMAGE_TOKEN]},
                                              replace_extra_special_tokens=False)
    if tokenizer.pad_token is None:
        added += tokenizer.add_special_tokens({"pad_token": PAD_TOKEN})
    if tokenizer.bos_token is None:
        tokenizer.bos_token = tokenizer.eos_token
    if not has_generation_block(getattr(tokenizer, "chat_template", None)):
        tokenizer.chat_template = CHAT_TEMPLATE
    return added


def image_token_id(tokenizer) -> int:
    """The id of ``<image>``; raises if the tokenizer splits it into several tokens."""
    ids = tokenizer.encode(IMAGE_TOKEN, add_special_tokens=False)
    if len(ids) != 1:
        raise ValueError(f"{IMAGE_TOKEN!r} is not a single token in this tokenizer: {ids}")
    return ids[0]
