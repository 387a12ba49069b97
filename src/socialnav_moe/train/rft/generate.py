"""Answers of the RFT policy: batched greedy or seeded sampled generation, and the mean rewards
before and after training.
"""

from __future__ import annotations

from socialnav_moe.train.rft.adapters import RewardAdapter
from socialnav_moe.training_settings import RFTSettings


def generate(model, processor, rows: list[dict], *, n: int = 1, do_sample: bool = False,
             temperature: float = 1.0, max_new_tokens: int = 64, batch_size: int = 32,
             seed: int = 0) -> list[list[str]]:
    """``n`` answers per row (greedy when ``do_sample`` is False), batched with left padding.

    Sampling is seeded (``torch.manual_seed(seed)`` once, then the batches in order), so the
    same model, rows and seed give the same answers.
    """
    import torch

    from socialnav_moe.model.decode import with_image

    tok = processor.tokenizer
    per_batch = max(1, batch_size // max(1, n))
    out: list[list[str]] = []
    old_side = tok.padding_side
    if do_sample:
        torch.manual_seed(int(seed))
    was_training = model.training
    model.eval()
    try:
        tok.padding_side = "left"
        for i in range(0, len(rows), per_batch):
            chunk = rows[i:i + per_batch]
            batch = [with_image(r["prompt"], r["images"][0]) for r in chunk]
            inputs = processor.apply_chat_template(
                batch, add_generation_prompt=True, tokenize=True, return_dict=True,
                return_tensors="pt", processor_kwargs={"padding": True, "padding_side": "left"})
            inputs = {k: v.to(model.device) for k, v in inputs.items()}
            kw = dict(do_sample=True, temperature=float(temperature), top_p=1.0, top_k=0) if do_sample \
                else dict(do_sample=False)
            with torch.no_grad():
                ids = model.generate(**inputs, max_new_tokens=int(max_new_tokens), num_return_sequences=n,
                                     pad_token_id=tok.pad_token_id, eos_token_id=tok.eos_token_id, **kw)
            texts = [t.strip() for t in tok.batch_decode(ids[:, inputs["input_ids"].shape[1]:],
                                                         skip_special_tokens=True)]
            out += [texts[j * n:(j + 1) * n] for j in range(len(chunk))]
    finally:
        tok.padding_side = old_side
        model.train(was_training)
    return out


def mean_rewards(model, processor, rows: list[dict], reward: RewardAdapter, others: dict, settings: RFTSettings,
                 seed: int) -> dict:
    """Mean rewards of the model on ``rows``: greedy answers under every reward in ``others``
    (name -> RewardAdapter, the run's included), and ``eval_samples`` sampled answers per row
    (the training temperature, seed ``seed``) under the run's reward."""
    refs = [r["reference"] for r in rows]
    max_new = settings.grpo.max_completion_length
    greedy = [a[0] for a in generate(model, processor, rows, max_new_tokens=max_new)]
    result = {"greedy": {name: _mean(fn.score(greedy, refs)) for name, fn in others.items()}}
    k = settings.eval_samples
    if k > 0:
        sampled = generate(model, processor, rows, n=k, do_sample=True,
                           temperature=settings.grpo.temperature, max_new_tokens=max_new, seed=seed)
        flat = [a for group in sampled for a in group]
        result["sampled"] = {reward.name: _mean(reward.score(flat, [g for g in refs for _ in range(k)]))}
        result["sampled_n"] = k
    result["examples"] = [{"reference": r, "greedy": g} for r, g in list(zip(refs, greedy))[:3]]
    return result


def _mean(xs: list[float]) -> float:
    return float(sum(xs) / len(xs)) if xs else float("nan")
