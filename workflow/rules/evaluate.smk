# Evaluation: multi-turn greedy inference on the test split and its metrics, in one job
# (`evaluate` = predict + score; one process start per model). Every MoEFT model of every
# recipe and seed is evaluated; so are the final recipe's SFT-only and alignment-only models
# (the "SFT only" and "untrained" rows beside SocialNav-MoE), and its models fed blank images.

MOE_RUN = f"{RUN}/{{rft}}/moe-e{{experts}}k{{top_k}}"
BASELINE = "results/{profile}/bertscore_baseline.json"
ALIGN = "results/{profile}/{slm}-{vision}/align"


# kind: (model's stage folder, output folder, extra flags). "blank": the MoEFT model fed a constant
# grey image instead of each scene (does it use the image? issue 3), beside its own evaluation.
EVALUATIONS = {"moe": (MOE_RUN, MOE_RUN, ""), "sft": (RUN, RUN, ""), "align": (ALIGN, ALIGN, ""),
               "blank": (MOE_RUN, f"{MOE_RUN}/{C.BLANK_IMAGES}", " --blank-images")}

# BERTScore's rescaling baseline: a property of the metric's model and layer, computed once.
rule bertscore_baseline:
    input: store=ancient(STORE),
    output: BASELINE
    params: settings=stage_params("bertscore-baseline")
    log: "results/{profile}/logs/bertscore_baseline.log"
    threads: job_threads("report")        # a CPU job: a file lookup, or the metric model on a few pairs
    resources: **job_resources("report")
    conda: ENV
    shell: cli("bertscore-baseline", "report") + " --out {output} 2> {log}"


for _kind, (_stage, _out, _flags) in EVALUATIONS.items():
    rule:
        name: f"evaluate_{_kind}"
        input:
            model=f"{_stage}/model",
            data="results/{profile}/data/original",
            baseline=BASELINE,
            store=ancient(STORE),
        output:
            metrics=f"{_out}/metrics.json",
            predictions=f"{_out}/predictions.jsonl",
        params:
            recipe=eval_recipe(_kind),
            turns=lambda w: getattr(w, "turns", "multi"),
            seed=lambda w: getattr(w, "seed", 0),
            flags=_flags,
            settings=stage_params("evaluate"),
        log: f"{_out}/evaluate.log",
        threads: job_threads("evaluate")
        resources: **job_resources("evaluate")
        conda: ENV
        shell: cli("evaluate") + " --model {input.model} --data {input.data} --turns {params.turns}"
               " --recipe {params.recipe} --seed {params.seed} --baseline {input.baseline}{params.flags}"
               " --out $(dirname {output.metrics}) 2> {log}"


rule probe_lm:
    input:
        lm="results/{profile}/{slm}/pretrain_lm",
        tokenizer="results/{profile}/tokenizer",
        data="results/{profile}/data/original",
        store=ancient(STORE),
    output: "results/{profile}/{slm}/pretrain_lm_probe.json",
    params: settings=stage_params("probe-lm"),
    log: "results/{profile}/logs/probe_lm-{slm}.log",
    threads: job_threads("evaluate")
    resources: **job_resources("evaluate")
    conda: ENV
    shell: cli("probe-lm", "evaluate") + " --lm {input.lm} --tokenizer {input.tokenizer}"
           " --data {input.data} --out {output} 2> {log}"


rule metrics:
    input: metrics_targets(PROFILE),
