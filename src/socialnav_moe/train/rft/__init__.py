"""Reinforcement fine-tuning (paper Sec. III-C): the ``rft`` stage and its pieces.

* :mod:`.stage`: the ``python -m socialnav_moe rft`` handler (load, prompts, train, report).
* :mod:`.base`: settings, prompts (the dialogue up to the action question), TRL arguments.
* :mod:`.grpo`: GRPO / GSPO through TRL's ``GRPOTrainer`` (eqs. 2-5).
* :mod:`.dpo`: DPO pairs sampled from the SFT policy, TRL's ``DPOTrainer``.
* :mod:`.rewards`: the rewards of eqs. 6-10 as pure functions; :mod:`.adapters` wraps them as
  TRL reward functions (cached SSR scorer, timing).
* :mod:`.generate`: greedy and sampled answers of the policy, mean rewards before/after.
"""
