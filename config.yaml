# SocialNav-MoE reproduction: one config, three profiles. Validated against
# workflow/schemas/config.schema.yaml when the Snakefile loads (an unknown key or a bad value
# stops with one line naming it). Choose a profile with `--config profile=smoke|tiny|paper`.
profile: tiny

# Phrases that mark the action question of a dialogue (case-insensitive regular expressions).
# Used to find the action turn of raw LLaVA / SNEI files that carry no meta.turn_kinds.
action_question:
  - "what should the robot do( next)?"
  - "what action should the robot (take|do|perform)"
  - "what (is|would be) the robot'?s? next (action|move|step)"
  - "how should the robot (move|proceed|navigate)"

profiles:
  smoke:             # CI: seconds per rule
    seeds: [0]
    data:
      source: synthetic
      n_train: 24
      n_test: 8
      n_val: 4
      image_size: 32
      pretrain_scenes: 400
      seed: 1009
      annotator: preferred   # the planner's action (one consistent annotator); or sampled
    augment: {seed: 17, copies: 1}
    model:
      vision: {image_size: 32, patch: 8, hidden: 32, layers: 2, heads: 2, intermediate: 128}
      text: {hidden: 64, layers: 2, heads: 2, intermediate: 256, vocab_size: 512, max_positions: 512}
    pretrain_vision: {steps: 60, batch_size: 64, lr: 2.0e-3, weight_decay: 0.01, caption_hidden: 32, seed: 5}
    train:
      pretrain_lm: {epochs: 1, lr: 2.0e-3, batch_size: 16, max_samples: 200}
      align: {epochs: 1, lr: 1.0e-3, batch_size: 16, max_samples: 400, train_lm: true}
      # checkpoints: the interrupted-job test (tests/test_interrupt.py) resumes a killed SFT
      sft: {epochs: 2, lr: 2.0e-3, batch_size: 8, group_by_length: true, checkpoint_steps: 3}
      moeft: {epochs: 1, lr: 5.0e-4, batch_size: 8, aux_loss_coef: 0.01, renormalize: false}
      rft: {epochs: 1, lr: 1.0e-4, batch_size: 8, num_generations: 8, steps_per_generation: 2, beta: 0.04,
            epsilon_grpo: 0.2, epsilon_gspo: 3.0e-4, temperature: 1.0,
            max_completion_length: 24, max_prompts: 4, eval_samples: 2, dpo_beta: 0.1, dpo_batch_size: 2}
    metrics: {ssr_model: minilm, ssr_layers: 6}   # SSR reward scorer (bundled all-MiniLM-L6-v2)

  tiny:              # default: any laptop, CPU; the paper's split sizes
    # training seeds: the final recipe and its stages run all of them (5: the replicates that
    # give the claims' training variance, report/claims.py)
    seeds: [0, 1, 2, 3, 4]
    # seeds per table: the first N of `seeds` (2: the claims' stability check has two halves)
    table_seeds: {table2_accuracy: 2, table3_slm: 2, table4_topk: 2, table5_vision: 2,
                  table6_vision_training: 2, table7_rft: 2, table8_reward: 2, table9_turns: 2}
    data:
      source: synthetic
      n_train: 265
      n_test: 500            # test scenes (the report's); more than the paper's 60, to decide claims
      n_val: 200             # validation scenes (val.jsonl): configuration choices are made on these
      image_size: 64
      pretrain_scenes: 20000
      seed: 2026
      annotator: preferred
    augment: {seed: 17, copies: 1}
    model:
      vision: {image_size: 64, patch: 8, hidden: 64, layers: 2, heads: 4, intermediate: 256}
      text: {hidden: 64, layers: 4, heads: 4, intermediate: 256, vocab_size: 1024, max_positions: 512}
    # the towers' own pretraining on the corpus (steps: optimiser steps of `batch_size` images)
    pretrain_vision: {steps: 9600, batch_size: 128, lr: 2.0e-3, weight_decay: 0.01, caption_hidden: 64, seed: 5}
    train:             # how each setting was chosen: docs/experiments.md
      # the language models' own pretraining, text only: the corpus scenes' dialogues, once per SLM
      pretrain_lm: {epochs: 2, lr: 3.0e-3, batch_size: 32, max_samples: 20000}
      # Step I on the corpus: each scene's description (its dialogue's first question and answer),
      # the tower and the language model trained too
      align: {epochs: 5, lr: 2.0e-3, batch_size: 16, max_samples: 20000, train_lm: true, train_tower: true,
              caption_source: first_turn}
      sft: {epochs: 7, lr: 3.0e-3, batch_size: 16}
      # renormalize: the top-k weights of eq. 12 renormalised over the k (the paper profile: as written)
      moeft: {epochs: 3, lr: 1.0e-3, batch_size: 16, aux_loss_coef: 0.01, renormalize: true}
      # max_prompts null: every training prompt; eval_prompts: held-out prompts of the before/after
      # reward; max_completion_length in tokens (the action answers take at most 13)
      rft: {epochs: 1, lr: 1.0e-4, batch_size: 8, num_generations: 8, steps_per_generation: 2, beta: 0.04,
            epsilon_grpo: 0.2, epsilon_gspo: 3.0e-4, temperature: 1.5,
            max_completion_length: 16, max_prompts: null, eval_prompts: 100, eval_samples: 4,
            dpo_beta: 0.1, dpo_batch_size: 4}
    # the SSR reward's scorer and layer; the evaluation's BERTScore uses another layer (eval:)
    metrics: {ssr_model: minilm, ssr_layers: 4}   # SSR reward scorer (bundled all-MiniLM-L6-v2)
    eval: {bertscore_model: minilm, bertscore_layers: 6}
    # the dataset report's data checks: probe scenes (train, held-out) and epochs, twins per test scene
    checks: {visibility_scenes: 20000, visibility_heldout: 1000, visibility_epochs: 15, twin_samples: 40}

  paper:             # GPU cluster: real SNEI and the paper's checkpoints
    seeds: [0]
    # What one job of each rule group asks the scheduler for (Snakemake threads / resources; the
    # SLURM executor, profiles/slurm, turns them into sbatch requests). Memory: the model-state
    # estimate of `python -m socialnav_moe sizes` (host side: the weights are loaded there first)
    # with room for the data; runtimes are first guesses from the paper's epochs, not measured.
    resources:
      import_snei: {threads: 4, mem_mb: 16000, runtime: 30}
      augment: {threads: 4, mem_mb: 16000, runtime: 60}
      align: {threads: 8, gpu: 1, cpus_per_gpu: 8, mem_mb: 64000, runtime: 1440}
      sft: {threads: 8, gpu: 1, cpus_per_gpu: 8, mem_mb: 96000, runtime: 720}
      rft: {threads: 8, gpu: 1, cpus_per_gpu: 8, mem_mb: 128000, runtime: 1440}
      moeft: {threads: 8, gpu: 1, cpus_per_gpu: 8, mem_mb: 128000, runtime: 720}
      evaluate: {threads: 4, gpu: 1, cpus_per_gpu: 4, mem_mb: 64000, runtime: 120}
      report: {threads: 1, mem_mb: 8000, runtime: 30}
    data:
      source: snei
      snei:
        annotations: data/SNEI/snei_llava.json   # LLaVA-format JSON array or JSON Lines
        images: data/SNEI/images
        n_test: 60                               # random split of the 325 images ...
        split_seed: 0
        test_ids: null                           # ... or a file with one test id per line
    augment: {seed: 17, copies: 1}
    model:
      checkpoints:
        siglip: google/siglip-so400m-patch14-384
        clip: openai/clip-vit-large-patch14-336
        phi: microsoft/phi-2
        qwen: Qwen/Qwen1.5-1.8B
        stablelm: stabilityai/stablelm-2-1_6b
    train:                     # Section IV-A
      # gradient checkpointing in every stage: without it the activations of a 5.7 B model at
      # these batch sizes come on top of the model state of `sizes` (46-63 GB)
      align: {epochs: 1, lr: 1.0e-3, batch_size: 32, max_samples: null, train_lm: false,
              corpus: data/LLaVA-Pretrain/blip_laion_cc_sbu_558k.json,   # LLaVA-558K, images/ beside it
              gradient_checkpointing: true, dataloader_workers: 8, checkpoint_steps: 1000}
      # checkpoint_steps: a job killed at its wall-time limit resumes from its last checkpoint
      sft: {epochs: 20, lr: 2.0e-5, batch_size: 4, gradient_checkpointing: true, checkpoint_steps: 250}
      moeft: {epochs: 20, lr: 2.0e-6, batch_size: 4, aux_loss_coef: 0.01, renormalize: false,
              gradient_checkpointing: true, checkpoint_steps: 250}
      # RFT: 3 epochs, lr 2e-6, group size 8 (Sec. IV-A); beta, clip, temperature: GRPO/GSPO papers
      rft: {epochs: 3, lr: 2.0e-6, batch_size: 16, num_generations: 8, steps_per_generation: 4, beta: 0.04,
            epsilon_grpo: 0.2, epsilon_gspo: 3.0e-4, temperature: 1.0,
            max_completion_length: 128, max_prompts: null, eval_samples: 4, dpo_beta: 0.1, dpo_batch_size: 4,
            gradient_checkpointing: true, checkpoint_steps: 100}
    metrics: {ssr_model: bert-base-uncased, ssr_layers: 9}   # SSR: "a pretrained BERT encoder" (bert_score's layer for it)
    eval: {bertscore_model: roberta-large, bertscore_layers: 17, rescale_with_baseline: true}  # bert_score's English default

# Off-the-shelf API baselines of Table I/II (`python -m socialnav_moe baseline --name ...`): any
# OpenAI-compatible chat-completions endpoint; the key is read from the variable api_key_env only.
# params_total: the estimates the paper cites.
baselines:
  - {name: gpt-4o, base_url: "https://api.openai.com/v1", model: gpt-4o, api_key_env: OPENAI_API_KEY,
     params_total: 2.0e+11}
  - {name: claude, base_url: "https://api.anthropic.com/v1/", model: claude-sonnet-4-5,
     api_key_env: ANTHROPIC_API_KEY, params_total: 1.75e+11}

# The paper's final SocialNav-MoE (Sections IV-A, IV-C).
final:
  slm: phi
  vision: siglip
  vision_frozen: true
  turns: multi
  dataset: augmented
  rft: gspo-ssr                # none | dpo | <grpo|gspo>-<hard|char|ssr>, or {method, reward}
  moe: {experts: 4, top_k: 1}

# Every table of the paper as overrides of `final`. Rows that differ only by a recipe
# already listed are the same job (the DAG is the union of all recipes).
ablations:
  table1_efficiency:
    - {}
  table2_accuracy:
    - {dataset: original}
    - {dataset: augmented}
  table3_slm:                  # SigLIP, without RFT
    - {slm: phi, rft: none}
    - {slm: qwen, rft: none}
    - {slm: stablelm, rft: none}
  table4_topk:                 # without RFT
    - {rft: none, moe: {experts: 1, top_k: 1}}
    - {rft: none, moe: {experts: 2, top_k: 1}}
    - {rft: none, moe: {experts: 2, top_k: 2}}
    - {rft: none, moe: {experts: 3, top_k: 1}}
    - {rft: none, moe: {experts: 3, top_k: 2}}
    - {rft: none, moe: {experts: 3, top_k: 3}}
    - {rft: none, moe: {experts: 4, top_k: 1}}
    - {rft: none, moe: {experts: 4, top_k: 2}}
    - {rft: none, moe: {experts: 4, top_k: 3}}
    - {rft: none, moe: {experts: 4, top_k: 4}}
  table5_vision:               # 4 experts top-1, without RFT
    - {vision: clip, rft: none}
    - {vision: siglip, rft: none}
  table6_vision_training:      # SigLIP, without RFT
    - {vision_frozen: true, rft: none}
    - {vision_frozen: false, rft: none}
  table7_rft:                  # 4 experts top-1
    - {rft: dpo}
    - {rft: grpo-ssr}
    - {rft: gspo-ssr}
  table8_reward:               # GSPO
    - {rft: gspo-hard}
    - {rft: gspo-char}
    - {rft: gspo-ssr}
  table9_turns:
    - {rft: none, turns: multi}
    - {rft: none, turns: single}
    - {rft: gspo-ssr, turns: multi}
    - {rft: gspo-ssr, turns: single}
