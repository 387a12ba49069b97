# Training: foundation stages once per profile (tokenizer, vision pretraining, language-model
# pretraining (smoke/tiny), Step I alignment), then per recipe and seed: Step II SFT -> RFT -> MoE fine-tuning (docs/architecture.md).

RUN = "results/{profile}/{slm}-{vision}/{frozen}-{turns}-{dataset}/seed{seed}/sft"

wildcard_constraints:
    slm="phi|qwen|stablelm",
    vision="siglip|clip",
    frozen="frozen|trained",
    turns="multi|single",
    dataset="original|augmented",
    seed=r"\d+",
    rft="none|dpo|(grpo|gspo)-(hard|char|ssr)",
    experts=r"\d+",
    top_k=r"\d+",


rule mlflow_store:
    output: STORE,
    log: "results/logs/mlflow_store.log",
    run:
        from pathlib import Path
        from socialnav_moe import tracking
        tracking.init_store(list(config["profiles"]))
        Path(output[0]).touch()  # with MLFLOW_TRACKING_URI (a server) this file is only a marker


rule tokenizer:
    input:
        data=f"{DATA}/augmented",
        corpus=f"{DATA}/pretrain",
        store=ancient(STORE),
        shipped=shipped_input("tokenizer"),
    output: directory("results/{profile}/tokenizer"),
    params:
        settings=stage_params("tokenizer"),
        shipped=shipped_arg("tokenizer"),
    log: "results/{profile}/logs/tokenizer.log",
    threads: job_threads("tokenizer")
    resources: **job_resources("tokenizer")
    conda: ENV
    shell: cli("tokenizer") + " --data {input.data} --corpus {input.corpus}{params.shipped} --out {output} 2> {log}"


rule pretrain_vision:
    input:
        corpus=f"{DATA}/pretrain",
        data=f"{DATA}/original",
        store=ancient(STORE),
        shipped=shipped_input("pretrain_vision"),
    output: directory("results/{profile}/{vision}/pretrain_vision"),
    params:
        settings=stage_params("pretrain-vision"),
        shipped=shipped_arg("pretrain_vision"),
    log: "results/{profile}/logs/pretrain_vision-{vision}.log",
    threads: job_threads("pretrain_vision")
    resources: **job_resources("pretrain_vision")
    conda: ENV
    shell: cli("pretrain-vision") + " --vision {wildcards.vision} --corpus {input.corpus}"
           " --data {input.data}{params.shipped} --out {output} 2> {log}"


rule pretrain_lm:
    input:
        corpus=f"{DATA}/pretrain",
        tokenizer="results/{profile}/tokenizer",
        store=ancient(STORE),
        shipped=shipped_input("pretrain_lm"),
    output: directory("results/{profile}/{slm}/pretrain_lm"),
    params:
        settings=stage_params("pretrain-lm"),
        shipped=shipped_arg("pretrain_lm"),
    log: "results/{profile}/logs/pretrain_lm-{slm}.log",
    threads: job_threads("pretrain_lm")
    resources: **job_resources("pretrain_lm")
    conda: ENV
    shell: cli("pretrain-lm") + " --slm {wildcards.slm} --tokenizer {input.tokenizer}"
           " --corpus {input.corpus}{params.shipped} --out {output} 2> {log}"


rule align:
    input:
        unpack(foundation_inputs),
        store=ancient(STORE),
        shipped=shipped_input("align"),
    output: directory("results/{profile}/{slm}-{vision}/align/model"),
    params:
        foundation=foundation_args,
        settings=stage_params("align"),
        shipped=shipped_arg("align"),
    log: "results/{profile}/logs/align-{slm}-{vision}.log",
    threads: job_threads("align")
    resources: **job_resources("align")
    conda: ENV
    shell: cli("align") + " --slm {wildcards.slm} --vision {wildcards.vision} {params.foundation}"
           "{params.shipped} --out {output} 2> {log}"


# The foundation as it ships (foundation/<profile>/: every artifact above and the data checks,
# with a manifest). `make foundation` rebuilds it from scratch and ships it.
rule ship_foundation:
    input: lambda w: [f"results/{w.profile}/{name}" for name in foundation_artifacts(w)],
    output: "foundation/{profile}/manifest.json",
    params: artifacts=lambda w: json.dumps(foundation_artifacts(w), sort_keys=True),
    log: "results/{profile}/logs/ship_foundation.log",
    conda: ENV
    shell: cli("ship-foundation", "report") + " --results results/{wildcards.profile}"
           " --artifacts {params.artifacts:q} --out foundation/{wildcards.profile} 2> {log}"


rule sft:
    input:
        init="results/{profile}/{slm}-{vision}/align/model",
        data=f"{DATA}/{{dataset}}",
        store=ancient(STORE),
    output: directory(f"{RUN}/model"),
    params:
        frozen=lambda w: str(w.frozen == "frozen").lower(),
        recipe=lambda w: C.Recipe.from_wildcards(w).sft_tag,
        settings=stage_params("sft"),
    log: f"{RUN}/sft.log",
    threads: job_threads("sft")
    resources: **job_resources("sft")
    conda: ENV
    shell: cli("sft") + " --init {input.init} --data {input.data} --turns {wildcards.turns}"
           " --vision-frozen {params.frozen} --seed {wildcards.seed} --recipe {params.recipe}"
           " --out {output} 2> {log}"


rule rft:
    input:
        init=f"{RUN}/model",
        data=f"{DATA}/{{dataset}}",
        store=ancient(STORE),
    output:
        model=directory(f"{RUN}/{{rft}}/model"),
        summary=f"{RUN}/{{rft}}/rft.json",
    wildcard_constraints: rft="dpo|(grpo|gspo)-(hard|char|ssr)",
    params:
        method=rft_args,
        frozen=lambda w: str(w.frozen == "frozen").lower(),
        recipe=lambda w: C.Recipe.from_wildcards(w).rft_tag,
        settings=stage_params("rft"),
    log: f"{RUN}/{{rft}}/rft.log",
    threads: job_threads("rft")
    resources: **job_resources("rft")
    conda: ENV
    shell: cli("rft") + " --init {input.init} --data {input.data} --turns {wildcards.turns}"
           " {params.method} --vision-frozen {params.frozen} --seed {wildcards.seed}"
           " --recipe {params.recipe} --out $(dirname {output.model}) 2> {log}"


rule moeft:
    input:
        init=moeft_init,
        data=f"{DATA}/{{dataset}}",
        store=ancient(STORE),
    output: directory(f"{RUN}/{{rft}}/moe-e{{experts}}k{{top_k}}/model"),
    params:
        recipe=recipe_slug,
        settings=stage_params("moeft"),
    log: f"{RUN}/{{rft}}/moe-e{{experts}}k{{top_k}}/moeft.log",
    threads: job_threads("moeft")
    resources: **job_resources("moeft")
    conda: ENV
    shell: cli("moeft") + " --init {input.init} --data {input.data} --turns {wildcards.turns}"
           " --experts {wildcards.experts} --top-k {wildcards.top_k} --seed {wildcards.seed}"
           " --recipe {params.recipe} --out {output} 2> {log}"


rule final_model:
    input: [f"{C.run_dir(PROFILE, C.final_recipe(config), s)}/model" for s in settings(PROFILE).seeds],


rule models_without_rft:
    input: model_targets(PROFILE, rft_methods={"none"}),


rule models:
    input: model_targets(PROFILE),
