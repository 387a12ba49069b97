# JSON Schema of config.yaml (workflow/schemas/config.schema.yaml links here, so that the
# Snakefile and the package validate against one file). Types and ranges only: the defaults of
# optional keys live in the dataclasses of socialnav_moe/settings.py.
$schema: "https://json-schema.org/draft/2020-12/schema"
title: socialnav-moe config
type: object
additionalProperties: false
required: [profile, profiles, final, ablations]
properties:
  profile: {enum: [smoke, tiny, paper]}
  # take the committed foundation (foundation/<profile>/) where its manifest matches the settings;
  # false: build every foundation stage here (`make foundation` rebuilds and ships it)
  shipped_foundation: {enum: [true, false, "true", "false"]}   # `--config shipped_foundation=false` is a string
  action_question:
    type: array
    minItems: 1
    items: {type: string, minLength: 1}
  profiles:
    type: object
    additionalProperties: false
    required: [smoke, tiny, paper]
    properties:
      smoke: {$ref: "#/$defs/profile"}
      tiny: {$ref: "#/$defs/profile"}
      paper: {$ref: "#/$defs/profile"}
  final: {$ref: "#/$defs/recipe"}
  baselines:                   # off-the-shelf API models (evaluate/baselines.py, `baseline`)
    type: array
    items:
      type: object
      additionalProperties: false
      required: [name, base_url, model, api_key_env]
      properties:
        name: {type: string, minLength: 1}
        base_url: {type: string, minLength: 1}          # an OpenAI-compatible chat-completions API
        model: {type: string, minLength: 1}
        api_key_env: {type: string, pattern: "^[A-Za-z_][A-Za-z0-9_]*$"}  # the key's variable
        max_tokens: {type: integer, minimum: 1}
        timeout_s: {type: number, exclusiveMinimum: 0}
        params_total: {type: [number, "null"], minimum: 0}  # an estimate, for the efficiency table
  ablations:
    type: object
    additionalProperties: false
    properties:
      table1_efficiency: {$ref: "#/$defs/rows"}
      table2_accuracy: {$ref: "#/$defs/rows"}
      table3_slm: {$ref: "#/$defs/rows"}
      table4_topk: {$ref: "#/$defs/rows"}
      table5_vision: {$ref: "#/$defs/rows"}
      table6_vision_training: {$ref: "#/$defs/rows"}
      table7_rft: {$ref: "#/$defs/rows"}
      table8_reward: {$ref: "#/$defs/rows"}
      table9_turns: {$ref: "#/$defs/rows"}

$defs:
  rows:
    type: array
    minItems: 1
    items: {$ref: "#/$defs/override"}

  rft:
    oneOf:
      - {type: string, pattern: "^(none|dpo|(grpo|gspo)-(hard|char|ssr))$"}
      - type: object
        additionalProperties: false
        required: [method]
        properties:
          method: {enum: [none, dpo, grpo, gspo]}
          reward: {enum: [hard, char, ssr, null]}

  moe:
    type: object
    additionalProperties: false
    required: [experts, top_k]
    properties:
      experts: {type: integer, minimum: 1, maximum: 16}
      top_k: {type: integer, minimum: 1, maximum: 16}


  recipe:                      # a full recipe: every field of an override, all required
    allOf:
      - {$ref: "#/$defs/override"}
      - required: [slm, vision, vision_frozen, turns, dataset, rft, moe]

  override:
    type: object
    additionalProperties: false
    properties:
      slm: {enum: [phi, qwen, stablelm]}
      vision: {enum: [siglip, clip]}
      vision_frozen: {type: boolean}
      turns: {enum: [multi, single]}
      dataset: {enum: [original, augmented]}
      rft: {$ref: "#/$defs/rft"}
      moe: {$ref: "#/$defs/moe"}

  profile:
    type: object
    additionalProperties: false
    required: [seeds, data, augment, model, train, metrics]
    properties:
      seeds:
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: integer, minimum: 0}
      table_seeds:             # a table's recipes run with the first N seeds (unlisted: all)
        type: object
        additionalProperties: {type: integer, minimum: 1}
      resources:               # per rule group: what one job asks the scheduler for
        type: object
        propertyNames: {enum: [synth, import_snei, augment, tokenizer, pretrain_vision, pretrain_lm,
                               align, sft, rft, moeft, evaluate, checks, report]}
        additionalProperties:
          type: object
          additionalProperties: false
          properties:
            threads: {type: integer, minimum: 1}
            gpu: {type: integer, minimum: 0}
            mem_mb: {type: integer, minimum: 1}
            runtime: {type: integer, minimum: 1}      # minutes
            cpus_per_gpu: {type: integer, minimum: 1}
            # gpu > 1 (training stages): the accelerate config file of the launch, one process
            # per GPU (workflow/accelerate/ddp.yaml or zero2.yaml)
            launcher: {type: string, minLength: 1}
      data: {$ref: "#/$defs/data"}
      model: {$ref: "#/$defs/model"}
      pretrain_vision: {$ref: "#/$defs/pretrain_vision"}
      train: {$ref: "#/$defs/train"}
      metrics: {$ref: "#/$defs/metrics"}
      eval: {$ref: "#/$defs/eval"}
      checks:                  # the data checks of a synthetic set, shown in the dataset report
        type: object
        additionalProperties: false
        properties:
          visibility_scenes: {type: integer, minimum: 2}   # probe training scenes (corpus)
          visibility_heldout: {type: integer, minimum: 1}  # held-out scenes (fine-tuning stream)
          visibility_epochs: {type: integer, minimum: 1}
          twin_samples: {type: integer, minimum: 0}        # twins per test scene (0: no determinacy check)
      augment:
        type: object
        additionalProperties: false
        required: [seed, copies]
        properties:
          seed: {type: integer, minimum: 0}
          copies: {type: integer, minimum: 1, maximum: 8}

  data:
    type: object
    required: [source]
    oneOf:
      - additionalProperties: false
        required: [source, n_train, n_test, image_size, pretrain_scenes, seed]
        properties:
          source: {const: synthetic}
          n_train: {type: integer, minimum: 1}
          n_test: {type: integer, minimum: 1}
          n_val: {type: integer, minimum: 0}
          image_size: {type: integer, minimum: 16, maximum: 1024}
          pretrain_scenes: {type: integer, minimum: 0}
          seed: {type: integer, minimum: 0}
          annotator: {enum: [preferred, sampled]}
      - additionalProperties: false
        required: [source, snei]
        properties:
          source: {const: snei}
          snei:
            type: object
            additionalProperties: false
            required: [annotations, images, n_test, split_seed]
            properties:
              annotations: {type: string, minLength: 1}
              images: {type: string, minLength: 1}
              n_test: {type: integer, minimum: 1}
              split_seed: {type: integer, minimum: 0}
              test_ids: {type: [string, "null"]}

  model:
    type: object
    additionalProperties: false
    properties:
      vision:                  # a tiny tower built from a transformers config (smoke/tiny)
        type: object
        additionalProperties: false
        required: [image_size, patch, hidden, layers, heads, intermediate]
        properties:
          image_size: {type: integer, minimum: 8}
          patch: {type: integer, minimum: 1}
          hidden: {type: integer, minimum: 4}
          layers: {type: integer, minimum: 1}
          heads: {type: integer, minimum: 1}
          intermediate: {type: integer, minimum: 4}
      text:                    # a tiny language model built from a transformers config
        type: object
        additionalProperties: false
        required: [hidden, layers, heads, intermediate, vocab_size, max_positions]
        properties:
          hidden: {type: integer, minimum: 4}
          layers: {type: integer, minimum: 1}
          heads: {type: integer, minimum: 1}
          intermediate: {type: integer, minimum: 4}
          vocab_size: {type: integer, minimum: 64}
          max_positions: {type: integer, minimum: 64}
      checkpoints:             # paper profile: hub names or local folders, per architecture
        type: object
        additionalProperties: false
        required: [siglip, clip, phi, qwen, stablelm]
        properties:
          siglip: {type: string}
          clip: {type: string}
          phi: {type: string}
          qwen: {type: string}
          stablelm: {type: string}
    oneOf:
      - required: [vision, text]
      - required: [checkpoints]

  pretrain_vision:             # smoke/tiny: stand-in for the published encoders' pretraining
    type: object
    additionalProperties: false
    required: [steps, batch_size, lr, weight_decay, caption_hidden, seed]
    properties:
      steps: {type: integer, minimum: 1}
      batch_size: {type: integer, minimum: 2}
      lr: {type: number, exclusiveMinimum: 0}
      weight_decay: {type: number, minimum: 0}
      caption_hidden: {type: integer, minimum: 4}
      seed: {type: integer, minimum: 0}

  stage:                       # optimiser settings of one training stage
    type: object
    required: [epochs, lr, batch_size]
    properties:
      epochs: {type: number, exclusiveMinimum: 0}
      lr: {type: number, exclusiveMinimum: 0}
      batch_size: {type: integer, minimum: 1}
      weight_decay: {type: number, minimum: 0}
      warmup_ratio: {type: number, minimum: 0, maximum: 1}
      gradient_checkpointing: {type: boolean}  # non-reentrant activation checkpointing
      checkpoint_steps: {type: [integer, "null"], minimum: 1}  # a resumable checkpoint every N steps
      gradient_accumulation_steps: {type: integer, minimum: 1}  # global batch: batch_size x this x GPUs
      dataloader_workers: {type: integer, minimum: 0}  # processes that open the images
      group_by_length: {type: boolean}       # batches of similar length (less padding)

  train:
    type: object
    additionalProperties: false
    required: [align, sft, moeft, rft]
    properties:
      # each stage: the common optimiser keys ($defs/stage) and its own (settings.py: one class a stage)
      pretrain_lm:             # smoke/tiny: text-only LM pretraining
        $ref: "#/$defs/stage"
        properties:
          max_samples: {type: [integer, "null"], minimum: 1}   # the first N corpus dialogues
        unevaluatedProperties: false
      align:
        $ref: "#/$defs/stage"
        properties:
          max_samples: {type: [integer, "null"], minimum: 1}   # the first N corpus captions
          train_lm: {type: boolean}              # also train the language model (tiny LMs)
          train_tower: {type: boolean}           # also train the vision tower (tiny towers)
          caption_source: {enum: [caption, first_turn]}  # corpus folder: the scene caption, or its dialogue's first pair
          corpus: {type: string}                 # real data: a LLaVA-format caption set
        unevaluatedProperties: false
      sft: {$ref: "#/$defs/stage", properties: {lora: {$ref: "#/$defs/lora"}}, unevaluatedProperties: false}
      moeft:
        $ref: "#/$defs/stage"
        properties:
          aux_loss_coef: {type: number, minimum: 0}   # the load-balancing loss
          renormalize: {type: boolean}                # renormalise the top-k weights (eq. 12)
        unevaluatedProperties: false
      rft: {$ref: "#/$defs/rft_stage"}

  lora:                        # LoRA (peft) on the language model; null: train all its weights
    type: [object, "null"]
    additionalProperties: false
    required: [r, alpha, targets]
    properties:
      r: {type: integer, minimum: 1}
      alpha: {type: number, exclusiveMinimum: 0}
      targets: {type: array, minItems: 1, items: {type: string, minLength: 1}}  # module-name suffixes
      dropout: {type: number, minimum: 0, maximum: 1}

  rft_stage:                   # RFT (train/rft/stage.py): GRPO / GSPO (TRL GRPOTrainer) and DPO
    type: object
    additionalProperties: false
    required: [epochs, lr, batch_size, num_generations, beta, temperature, max_completion_length]
    properties:
      epochs: {type: number, exclusiveMinimum: 0}
      lr: {type: number, exclusiveMinimum: 0}
      batch_size: {type: integer, minimum: 2}          # completions per optimiser step (x num_generations)
      num_generations: {type: integer, minimum: 2}     # group size G (paper: 8)
      steps_per_generation: {type: integer, minimum: 1}  # optimiser steps per rollout batch
      beta: {type: number, exclusiveMinimum: 0}        # KL coefficient of eq. 2
      epsilon_grpo: {type: number, exclusiveMinimum: 0, maximum: 1}   # clip, token-level ratios
      epsilon_gspo: {type: number, exclusiveMinimum: 0, maximum: 1}   # clip (1-e, 1+e), sequence ratios
      # clip above 1 for sequence ratios; unset or null: epsilon_gspo, the paper's symmetric clip of eq. 2
      # (the GSPO paper's own runs use 3e-4 / 4e-4)
      epsilon_high_gspo: {type: [number, "null"], exclusiveMinimum: 0, maximum: 1}
      # false: the KL of eq. 5 as the paper writes it (plain k3); true: TRL's importance-
      # weighted k3 (use_bias_correction_kl)
      kl_bias_correction: {type: boolean}
      gradient_checkpointing: {type: boolean}  # non-reentrant activation checkpointing
      checkpoint_steps: {type: [integer, "null"], minimum: 1}  # a resumable checkpoint every N steps
      lora: {$ref: "#/$defs/lora"}
      temperature: {type: number, exclusiveMinimum: 0}
      max_completion_length: {type: integer, minimum: 1}
      max_prompts: {type: [integer, "null"], minimum: 1}   # a fixed subset of the training prompts
      eval_prompts: {type: [integer, "null"], minimum: 1}  # prompts of the before/after reward
      eval_samples: {type: integer, minimum: 0}        # sampled answers per prompt, before/after
      weight_decay: {type: number, minimum: 0}
      dpo_beta: {type: number, exclusiveMinimum: 0}
      dpo_batch_size: {type: integer, minimum: 1}

  metrics:                     # scorers of the SSR reward (and the evaluation)
    type: object
    required: [ssr_model, ssr_layers]
    properties:
      ssr_model: {type: string, minLength: 1}          # "minilm" = the bundled all-MiniLM-L6-v2
      ssr_layers: {type: integer, minimum: 1}

  eval:                        # evaluation metrics (evaluate/score.py); defaults: settings.EvalSettings
    type: object
    additionalProperties: false
    properties:
      bertscore_model: {type: string, minLength: 1}    # unset: metrics.ssr_model
      bertscore_layers: {type: integer, minimum: 1}    # unset: metrics.ssr_layers, or bert_score's layer of the model
      rescale_with_baseline: {type: boolean}           # bert_score's baseline file, else the project's
      baseline_pairs: {type: integer, minimum: 10}     # project baseline: unrelated pairs
      sbert_model: {type: string, minLength: 1}        # SBERT-cos and SMS word vectors
      horizon_s: {type: number, exclusiveMinimum: 0}   # closed-loop check
